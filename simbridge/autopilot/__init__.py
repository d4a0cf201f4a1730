"""The PX4 imitation, split along PX4's modules and joined by the state records of ``state``:
commander, navigator, land_detector, receiver, flight_control (control, position_control),
streams, params, outbox. ``simbridge.core`` wires them into one vehicle."""
