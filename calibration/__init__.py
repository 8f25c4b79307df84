"""Dead-weight calibration of the telemetry torque sensor: points, fits, files."""

from calibration.file import (
    DEFAULT_MAX_AGE_DAYS,
    CalibrationFile,
    CalibrationFileError,
    age_warning,
    from_fit,
    load_calibration,
    parse_calibration,
)
from calibration.fit import FitResult, fit_points
from calibration.live import (
    ConsoleOperator,
    Load,
    Operator,
    ScriptedOperator,
    VoltageSource,
    run_procedure,
)
from calibration.points import (
    CalPoint,
    PointDefaults,
    PointsError,
    example_points_path,
    read_points_csv,
)
from calibration.settle import RejectedStep, SettleResult, Step, settle_points
from calibration.transfer import (
    Calibration,
    CheckedTorque,
    LinearCalibration,
    checked_torque_nm,
)

__all__ = [
    "DEFAULT_MAX_AGE_DAYS",
    "CalPoint",
    "Calibration",
    "CalibrationFile",
    "CalibrationFileError",
    "CheckedTorque",
    "ConsoleOperator",
    "FitResult",
    "LinearCalibration",
    "Load",
    "Operator",
    "PointDefaults",
    "PointsError",
    "RejectedStep",
    "ScriptedOperator",
    "SettleResult",
    "Step",
    "VoltageSource",
    "age_warning",
    "checked_torque_nm",
    "example_points_path",
    "fit_points",
    "from_fit",
    "load_calibration",
    "parse_calibration",
    "read_points_csv",
    "run_procedure",
    "settle_points",
]
