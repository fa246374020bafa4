"""Vehicle clients, one module per MAVLink microservice (command, mission, params, telemetry)."""
