"""The operator view: a live web page at the station (docs/operator-view.md).

``server`` (``OperatorView``, ``open_view``: the aiohttp server and pipeline consumer), ``address``
(``--view HOST:PORT``), ``render`` (the annotated station image), ``push`` (one browser's
newest-value slots), ``remote_site`` (the arm in 3D and the EE camera, from Zenoh), ``speed``
(``SpeedMeter``) and ``static/`` (the page).
"""
