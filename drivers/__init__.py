"""Device interfaces (Protocols) and real transports for the rig's four devices.

Filled in by the hardware-abstraction work; see ../docs/decisions.md.
"""
