"""The simulated glove and operator, the station's stand-in for a person and a Kinect.

``glove`` (geometry and colours), ``scenarios`` (seeded motions: ``wave``, ``occlusion``),
``kinect_model`` (the Kinect v1 sensor model), ``renderer`` (``GloveRenderer``), ``source``
(``SyntheticSource``: the ``synthetic:<scenario>`` sources), ``human`` and ``operator`` (the
simulated operator, ``SimulatedOperator``) and ``operator_source`` (``synthetic:operator``).
The camera factory (:mod:`operator_station.cameras.factory`) opens them like any camera.
"""
