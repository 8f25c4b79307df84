"""Dead-weight calibration of the telemetry torque sensor: points, fits, files."""
