"""The leader tractor of seed 004 (IYO-RGBD): detect it in the stereo camera, position it, track it.

``detector`` (the interface), three detectors chosen by ``vehicle.leader.detector``:
``depth_detector`` (no training: the nearest large object in the driving corridor),
``yolo_onnx`` (``learned``: a user's YOLOv5/v8 ONNX network through ``cv2.dnn``) and
``marker_detector`` (an ArUco board on the rear window, positioned by PnP); ``positioning``
(robust depth in the box → base_link), ``track`` (world-frame Kalman track, heading, speed,
breadcrumb path), ``estimator`` (one frame and pose → the estimate), ``component`` (the
``leader`` pipeline on the bus: ``/leader`` and ``/leader/path``; the detector registry) and
``scoring`` (seed 004 Table 4 against a reference, for ``agrihil eval leader``).
"""
