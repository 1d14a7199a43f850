"""The camera's images on their way in: decoding and the camera model (ROS-free).

What the live node, ``tcsfm replay``, the bag reader and training share between a message
and the tracker:

* :mod:`~tcsfm_ros.camera.images`: Image / CompressedImage fields -> ``[H,W,3]`` RGB or
  ``[H,W]`` grey uint8 (the one decoder; mono16 keeps its high byte).
* :mod:`~tcsfm_ros.camera.undistort`: the camera model of a CameraInfo (K, P, D, R and the
  distortion model), validated, and its undistortion to a pinhole image
  (:class:`~tcsfm_ros.camera.undistort.Undistorter`, cached by
  :class:`~tcsfm_ros.camera.undistort.CameraCache`).

It depends on core (the pinhole :class:`~tcsfm_ros.core.geometry.camera.Intrinsics`), numpy
and OpenCV only.
"""
