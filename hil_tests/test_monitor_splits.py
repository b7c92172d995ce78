"""A plant the segmenter cut in pieces counts once (perception/monitoring/splits.py), while
touching plants of one row and plants of neighbouring rows still count apart; and a tracklet's
majority class does not depend on the process's string hashing."""

from __future__ import annotations

import numpy as np

from agrihil.perception.monitoring.segmenter import Instance
from agrihil.perception.monitoring.splits import merge_split_plants
from agrihil.perception.monitoring.tracker import Detection, Tracklet

W, H = 160, 120
FRAMES = range(12)


def _box(u0: int, v0: int, u1: int, v1: int) -> np.ndarray:
    vv, uu = np.mgrid[v0:v1 + 1, u0:u1 + 1]
    return np.sort((vv * W + uu).ravel()).astype(np.int64)


def _track(tid: int, box: tuple[int, int, int, int], base_xy: tuple[float, float],
           sub_class: str = "crop", frames: range = FRAMES) -> Tracklet:
    dets = []
    for n in frames:  # the plant moves 4 px a frame, the vehicle 2 cm
        u0, v0, u1, v1 = box
        pix = _box(u0, v0 + 4 * n, u1, v1 + 4 * n)
        base = np.array([base_xy[0] - 0.02 * n, base_xy[1], 0.0])
        dets.append(Detection(Instance(pix, W, "plant", sub_class), n * 100_000_000,
                              np.ones(len(pix)), 0.01, 100.0, np.array([*base_xy, 0.0]),
                              np.eye(4), base_xyz=base))
    return Tracklet(tid, frames[-1] + 1, dets)


def test_the_pieces_of_one_plant_either_side_of_the_row_line_count_once() -> None:
    # one strawberry cut at the row line: two pieces side by side across the row (image u is
    # across), touching, at the same place along it, over the same frames
    left, right = _track(1, (40, 10, 69, 30), (1.20, 0.09)), _track(2, (70, 8, 95, 34),
                                                                    (1.21, -0.08))
    kept = merge_split_plants([left, right])
    assert [t.id for t in kept] == [1]


def test_touching_plants_of_a_row_and_plants_of_neighbouring_rows_count_apart() -> None:
    # two maize plants of one row touch but stand 12 cm apart along it (image v is along)
    a, b = _track(1, (60, 0, 80, 19), (1.30, 0.0)), _track(2, (60, 20, 80, 40), (1.18, 0.0))
    # two paddy plants of neighbouring rows at the same place along them, leaves apart
    c, d = _track(3, (10, 0, 25, 15), (1.25, 0.30)), _track(4, (30, 0, 45, 15), (1.25, 0.0))
    # a weed touching a crop at the same place along the row
    e, f = _track(5, (100, 0, 120, 20), (1.0, -0.3)), _track(6, (121, 0, 140, 20), (1.0, -0.5),
                                                             "weed")
    assert len(merge_split_plants([a, b, c, d, e, f])) == 6


def test_a_piece_that_hands_over_to_its_whole_plant_counts_once() -> None:
    # a maize leaf tracked alone (frames 0–11) while the plant far ahead is cut at it; from
    # frame 8 the whole plant is one mask, which starts its own tracklet (its centre jumps
    # beyond the leaf's radius): four frames shared, touching, 5 cm apart along the row
    leaf = _track(1, (40, 10, 55, 30), (1.25, 0.05), frames=range(12))
    whole = _track(2, (56, 8, 90, 34), (1.20, 0.0), frames=range(8, 24))
    assert [t.id for t in merge_split_plants([leaf, whole])] == [2]
    # two plants of a row 12 cm apart, the one behind entering the view as the other leaves
    a = _track(3, (60, 0, 80, 19), (1.30, 0.0), frames=range(12))
    b = _track(4, (60, 20, 80, 40), (1.18, 0.0), frames=range(8, 24))
    assert len(merge_split_plants([a, b])) == 2


def test_a_plant_lost_for_longer_than_alpha_and_found_again_counts_once() -> None:
    # a strawberry hidden for 0.8 s (8 frames, more than α = 5): a second tracklet, at the
    # same spot in the world; and two plants of a row 12 cm apart, one seen after the other
    before = _track(1, (40, 10, 60, 30), (1.25, 0.1), frames=range(12))
    after = _track(2, (40, 10, 60, 30), (1.27, 0.1), frames=range(20, 32))
    assert [t.id for t in merge_split_plants([before, after])] == [1]
    a = _track(3, (60, 0, 80, 19), (1.30, 0.0), frames=range(12))
    b = _track(4, (60, 0, 80, 19), (1.18, 0.0), frames=range(20, 32))
    assert len(merge_split_plants([a, b])) == 2


class _Salted(str):
    """A sub-class name whose hash puts it first in a set, as PYTHONHASHSEED may."""

    def __hash__(self) -> int:
        return 0 if str(self) == "weed" else 1


def test_a_tie_in_the_majority_class_goes_to_the_class_seen_first() -> None:
    t = _track(1, (40, 10, 60, 30), (1.0, 0.0))
    for n, d in enumerate(t.detections):
        d.instance.sub_class = _Salted("crop" if n < 6 else "weed")
    assert t.majority("sub_class") == "crop"
