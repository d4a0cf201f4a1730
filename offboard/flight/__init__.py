"""The flight: the plan both runners fly, the in-process runner, the sans-IO MAVLink flight
sequence (phases as data), the client-state rule and the report."""
