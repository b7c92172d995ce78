"""A counted plant's crop/weed class is decided over its track from colour, size and shape
(perception/monitoring/subclass.py): a small weed whose masks look crop-coloured counts as a
weed, a large crop whose masks look weed-tinted counts as crop, a crop-coloured weed half the
crop's size whose masks fill their boxes (the crop's long leaves do not) counts as a weed, in
the offline report and on the live pipeline's path."""

from __future__ import annotations

import numpy as np

from agrihil.messages import CameraIntrinsics
from agrihil.perception.monitoring.measure import FilterConfig
from agrihil.perception.monitoring.offline import OfflineMonitor, Run
from agrihil.perception.monitoring.segmenter import ClassicalSegmenter, Instance
from agrihil.perception.monitoring.subclass import SubClassifier
from agrihil.perception.monitoring.tracker import Detection, Tracker, TrackerConfig, Tracklet

W, H = 160, 120
K = CameraIntrinsics(W, H, 100.0, 100.0, 80.0, 60.0)


def _track(tid: int, colour_rel: float, area_cm2: float, start: int,
           pix: np.ndarray | None = None) -> Tracklet:
    """Twelve masks of one plant (``pix``, default a 20-pixel line); the segmenter's per-mask
    label comes from colour alone (weed above 1.07 × the crop's R/G), as
    ``ClassicalSegmenter`` labels them."""
    sub = "weed" if colour_rel > 1.07 else "crop"
    dets = []
    if pix is None:
        pix = np.arange(10 * W + 10, 10 * W + 30, dtype=np.int64)
    for n in range(12):
        inst = Instance(pix, W, "plant", sub, colour_rel=colour_rel)
        dets.append(Detection(inst, (start + n) * 100_000_000, np.ones(len(pix)),
                              area_cm2 * 1e-4, 100.0, np.array([tid * 0.3, 0.0, 0.0]),
                              np.eye(4)))
    return Tracklet(tid, start + 12, dets)


def _field() -> list[Tracklet]:
    """Six crops of ~180 cm², a 30 cm² weed whose masks read 1.05 (crop-coloured) and a
    200 cm² crop whose masks read 1.09 (weed-tinted); each track in its own time span, so
    none are pieces of one plant."""
    crops = [_track(i, 0.97 + 0.01 * i, 170 + 5 * i, 20 * i) for i in range(6)]
    return crops + [_track(10, 1.05, 30, 200), _track(11, 1.09, 200, 220)]


def _classes(tracks: list[Tracklet]) -> dict[int, str]:
    return {t.id: t.majority("sub_class") for t in tracks}


def test_offline_report_calls_the_small_crop_coloured_track_a_weed_and_the_large_tinted_one_crop(
) -> None:
    mon = OfflineMonitor(ClassicalSegmenter(), [Run("dynamic_radius_reprojection")],
                         FilterConfig())
    tracker = Tracker(TrackerConfig(), K, np.eye(4))
    tracker.finished = _field()
    mon.trackers = {"dynamic_radius_reprojection": tracker}
    classes = _classes(mon.counted()["dynamic_radius_reprojection"])
    assert classes[10] == "weed" and classes[11] == "crop"
    assert [classes[i] for i in range(6)] == ["crop"] * 6


def test_live_decisions_wait_for_a_crop_reference_and_keep_fruit_colourless_and_holed_tracks(
) -> None:
    field = _field()
    live = SubClassifier()
    first = field[:2] + [field[6]]  # two crops and the weed: too few crops for a reference
    live.observe(first)
    live.decide(first)
    assert _classes(first)[10] == "crop"  # the masks' vote stands
    rest = field[2:6] + [field[7]]
    live.observe(rest)
    live.decide(rest)
    assert _classes(rest)[11] == "crop"
    weed = _track(12, 1.05, 30, 300)
    fruit = _track(13, 1.05, 30, 320)
    for d in fruit.detections:
        d.instance.super_class, d.instance.sub_class = "fruit", "ripe"
    blind = _track(14, float("nan"), 30, 340)  # a learned segmenter's masks: no colour
    holes = _track(15, 1.05, 30, 360)  # most masks fail eq. 9: their area is no size
    for d in holes.detections[:8]:
        d.depth_share_pct = 20.0
    late = [weed, fruit, blind, holes]
    live.observe(late)
    live.decide(late)
    assert _classes(late) == {12: "weed", 13: "ripe", 14: "crop", 15: "crop"}


def test_the_report_scores_the_sub_class_per_counted_track_not_per_mask() -> None:
    from types import SimpleNamespace

    from agrihil.commands.monitor_report import _subclass
    from agrihil.figures import Figures

    mon = OfflineMonitor(ClassicalSegmenter(), [Run("dynamic_radius_reprojection")],
                         FilterConfig())
    tracker = Tracker(TrackerConfig(), K, np.eye(4))
    tracker.finished = _field()
    mon.trackers = {"dynamic_radius_reprojection": tracker}
    tracks = mon.counted()["dynamic_radius_reprojection"]
    cls = np.ones(12, int)
    cls[10] = 2  # the small crop-coloured track is a true weed; 11 is a true crop
    for t in tracks:
        for d in t.detections:
            d.truth_id = t.id
    figs = Figures("monitor", {})
    _subclass(figs, tracks, [d for t in tracks for d in t.detections], SimpleNamespace(cls=cls))
    f = figs.to_dict()["figures"]
    assert f["subclass_accuracy_ratio"] == 1.0  # every track's decided class is right
    assert f["subclass_mask_accuracy_ratio"] == 72 / 96  # the colour vote of 2 tracks is wrong


def _box(side: int, diagonals_only: bool) -> np.ndarray:
    """A side × side mask at (10, 10): filled (box fill 1), or its two diagonals (a plant of
    long thin leaves: box fill 2 / side)."""
    v, u = np.mgrid[0:side, 0:side]
    sel = (u == v) | (u == side - 1 - v) if diagonals_only else np.ones_like(u, bool)
    return np.sort(((v[sel] + 10) * W + u[sel] + 10).astype(np.int64))


def test_a_crop_coloured_weed_half_the_crops_size_counts_as_weed_by_its_compact_shape() -> None:
    """Colour 1.00 and half the crop's area give s = 0.04, under the threshold: only the shape
    (its masks fill their boxes, ten times the crop's 0.1) makes it a weed. A crop filling
    twice the crop's share stays crop."""
    crops = [_track(i, 0.97 + 0.01 * i, 170 + 5 * i, 20 * i, _box(20, True)) for i in range(6)]
    weed = _track(10, 1.00, 90, 200, _box(8, False))
    bushy = _track(11, 1.00, 180, 220, np.unique(np.concatenate(
        [_box(20, True), _box(20, True) + 1]).astype(np.int64)))  # fill ~0.2
    field = crops + [weed, bushy]
    live = SubClassifier()
    live.observe(field)
    live.decide(field)
    classes = _classes(field)
    assert classes[10] == "weed" and classes[11] == "crop"
    assert [classes[i] for i in range(6)] == ["crop"] * 6
