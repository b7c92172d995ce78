"""Crop monitoring while driving (seed 002): instance segmentation, area from depth,
tracking-via-segmentation counts and a world position for every counted plant or fruit.

- :mod:`.segmenter`  the instance-segmentation interface and the classical segmenter;
- :mod:`.plantnet`   the learned segmenter's network, targets, loss and decoding;
- :mod:`.plantnet_train`  training and scoring it (``agrihil train plant-seg``);
- :mod:`.learned`    the learned segmenter (the shipped model, OpenCV DNN runtime);
- :mod:`.registry`   segmenters by name (``monitoring.segmenter``, ``monitor --segmenter``);
- :mod:`.geometry`   area (eq. 5), depth share (eq. 9), back-projection, reprojection (eqs. 7–8);
- :mod:`.tracker`    Algorithm 1 with the IoU and dynamic-radius criteria;
- :mod:`.component`  the ``monitoring`` pipeline on the bus;
- :mod:`.scores`     μNAE (eq. 4), R² and per-row counts.
"""
