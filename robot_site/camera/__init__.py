"""The end-effector camera: :mod:`~robot_site.camera.ee_camera` (the distance ``d`` to the target,
AMT's input) and :mod:`~robot_site.camera.stream` (its JPEG stream to the operator)."""
