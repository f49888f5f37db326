"""The station's trackers: one interface, two kinds, one factory (``[tracker] kind``).

A tracker (:class:`.factory.HandTracker`) has ``stages`` (the names of its ``timings_s``),
``track(frame) -> HandEstimate`` for a frame :func:`operator_station.estimate.check_frame`
accepted, ``held(index, t_capture_s)`` (not tracking, its last pose) for one it did not, and
``close()``. Kinds:

``glove``  the paper's CamShift on the yellow glove and its markers (:mod:`.glove`)
``hands``  a bare hand by MediaPipe's landmarks (:mod:`.hands`; needs ``mediapipe`` and a model)

:func:`.factory.make_tracker` builds the kind ``config.tracker.kind`` names, importing its module
only then, so that the glove never loads MediaPipe; :func:`.factory.tracker_problem` says,
before anything opens, why it cannot run.
"""
