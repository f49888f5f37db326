"""The control cycle and its loop: :mod:`~robot_site.control.controller` (one deterministic
cycle, the stages in order), :mod:`~robot_site.control.cycle` (intake, the controller's step and
the telemetry, once per period) and :mod:`~robot_site.control.runtime` (the fixed-rate loop and
its clock)."""
