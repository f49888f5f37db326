"""The markerless tracker: a bare hand by MediaPipe's landmarks, its palm pose, the marker filter.

``tracker.HandsTracker(config).track(frame) -> HandEstimate``: MediaPipe's hand landmarks
(:mod:`.landmarker`) → the palm pose from depth or, without depth, from a PnP (:mod:`.palm`) →
the marker filter (§4, ``operator_station.filter``, kind ``[filter] kind``) over the palm
centre, thumb tip and index tip → the gripper from the pinch with the glove's hysteresis.
``tracking = false`` at once in a frame without the configured hand (or whose scores are below
``[tracker.hands]``'s confidences), so the site's HOLD, clutching and re-referencing work as
with the glove. The model is a ``.task`` bundle (:mod:`.model`); :func:`hands_problem` says
before anything opens why the tracker cannot run.
"""
