"""Camera sources of the station (as LeRobot's ``cameras/``): the interface and frame types in
``base`` (a frame's ground truth in ``truth``), the spec → source factory in ``factory``, one
module per implementation (``kinect``, ``realsense``, ``replay``; the synthetic sources are in
:mod:`operator_station.sim`), the recorder that writes replayable recordings, and ``retrying``
(a live camera reopened after a failure)."""
