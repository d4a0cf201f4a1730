"""The PX4 imitation, split along PX4's modules and joined by the state records of ``state``:

* ``commander``      arming and its preflight checks, the mode table, the failsafe progression
* ``navigator``      Takeoff / Land / Return / Hold setpoints; ``land_detector``
* ``receiver``       offboard setpoint validation: a ``Setpoint`` or a ``Rejection``
* ``flight_control`` which cascade entry runs each tick; ``position_control`` and ``control``
                     (attitude, rates, allocation) are the loops themselves
* ``streams``        rate tables, scheduler, MESSAGE_INTERVAL; ``messages`` the builders
* ``params``         the parameter table and the PARAM protocol
* ``outbox``         what goes out, and the rate-limited STATUSTEXT of rejections

``simbridge.core`` wires them into one vehicle behind an event API.
"""
