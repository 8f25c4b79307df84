"""Protocol emulators: the rig's wire protocols in front of the simulated hardware.

The I/O unit on a pseudo-terminal (``iounit``) and a CiA 402 drive on a python-can
virtual bus (``cia402``). Both run the real drivers end to end with no hardware.
Their threads only carry bytes; the Plant is stepped by the bench's clock.
"""
