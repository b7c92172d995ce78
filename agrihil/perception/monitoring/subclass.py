"""A counted plant's sub-class (crop or weed) decided once over its whole track, from its colour,
its size and its shape.

The segmenter labels each mask by colour alone (segmenter step 4: R/G above 1.07 × the frame's
crop), and a track took the majority of its masks' labels. Colour alone does not separate the
simulated crop from its weeds: over the counted tracks of the four recordings measured (maize
seeds 12 and 2, rice-paddy 11, strawberry 13) the crop's median R/G reaches 1.065–1.076 × the
crop reference at its 95th percentile, while the weeds start at 0.99–1.08 at their 5th; the
vote got 8, 14, 16 and 2 of those tracks wrong. Size does separate them: a weed's median visible
area is 0.16–0.25 × the crop's (its 95th percentile 0.15–0.5, rice 1.5), a crop's 5th
percentile 0.4–0.6 ×. So each counted plant track scores

    s = (c − 1) − ``area_weight`` · ln(A / A_crop)

with c its median R/G over the crop reference (``Instance.colour_rel``), A its median visible
area (eq. 5) and A_crop the median area of the tracks whose masks' vote says crop (the crop
outnumbers the weeds, so a few weeds among them move the median little); the track is a weed
when s > ``threshold``. A crop-sized plant is a weed from c > 1.13, one a fifth of the crop's
size from c > 1.03. ``area_weight`` 0.06 and ``threshold`` 0.13 sit in the middle of the
values with no wrong track on maize seed 12 (full frames and five-frame skips); held out,
maize seed 2 drops from 14 wrong tracks to 5, rice-paddy 11 from 16 to 3, strawberry 13 from
2 to 1. No truth enters: the reference is the run's own tracks.

Counts per row (μNAE, dynamic radius with reprojection, depth filter on; seed 12 fitted, the
others held out): rice-paddy 11 0.071 → 0.009, strawberry 13 0.077 → 0.052, with five-frame
skips maize 2 0.068 → 0.042, rice 0.089 → 0.034, strawberry 0.103 → 0.077; the mean of the
four 0.070 → 0.057 (skips 0.079 → 0.056). Maize gets worse (seed 12 0.052 → 0.076, skips
0.055 → 0.069; seed 2 0.079 → 0.090): its weeds counted as crop had
cancelled plants missed as too short and doubles in the same rows (seed 12: no plant is now of
the wrong class, 79 → 83 right, and the misses and doubles are what is left). Without the depth
filter rice counts more than before (0.145 → 0.182): those runs already overcount, and the crops
the vote called weeds had hidden part of it (strawberry 0.253 → 0.279).

Shape: colour and size leave maize seed 2's five weeds called crop (s 0.04–0.11: crop-coloured
and half the crop's size). Those weeds are compact blobs, and the crop's long leaves are not: the
share of a mask's box its pixels fill (median over the track, the same masks as the colour)
is, over the run's crop-voted tracks' median F_crop, 0.4–1.4 for every maize crop (seeds 12
and 2, 177 tracks) and 3.6–4.2 for those five weeds. A track is also a weed when
F / F_crop > ``fill_ratio`` (2.5, between the two on maize). Held out: the rice-paddy 11
crops reach 1.4 and strawberry 13's 1.7 (its weeds are sparser than its crop, 0.2–1.7, so the
rule only looks upward). The counts above are before this rule; with it (μNAE, dynamic
radius with reprojection) maize seed 2 goes 0.056 → 0.022 (five-frame skips 0.065 → 0.045),
seed 12 and both strawberry seeds are unchanged, and rice-paddy 11 goes 0.011 → 0.015: one of
its two weeds counted as crop is now a weed, and it had cancelled a missed crop in its row.

Live (the ``monitoring`` pipeline publishes a track when it ends) A_crop is the median over
the tracks counted so far; until ``min_reference`` tracks have voted crop, the vote stands.
Fruit tracks, masks without a colour (a learned segmenter) and tracks whose masks mostly fail
the depth filter (eq. 9: their areas come from too few depth pixels) keep the vote.

Hand-written: two features and one linear boundary, fitted by a grid search on one seed; a
learned classifier (scikit-learn) would need more labelled recordings than the four there are.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from agrihil.perception.monitoring.segmenter import PLANT, Instance
from agrihil.perception.monitoring.tracker import Tracklet


@dataclass
class SubClassConfig:
    area_weight: float = 0.06
    threshold: float = 0.13
    min_reference: int = 5  # crop-voted tracks before their median area is the reference
    fill_ratio: float = 2.5  # box fill over the crop's above which a track is a weed


def track_features(t: Tracklet, min_share_pct: float = 50.0) -> tuple[float, float]:
    """(median colour over the crop reference, median visible area m²) over a track's masks
    whose depth share passes eq. 9 (an area from holes in the depth is no size); NaN colour
    when under half of its masks pass or none has a colour."""
    dets = [d for d in t.detections if d.depth_share_pct > min_share_pct]
    colour = [d.instance.colour_rel for d in dets]
    if 2 * len(dets) < len(t.detections) or not np.isfinite(colour).any():
        return float("nan"), float(np.median([d.area_m2 for d in t.detections]))
    return float(np.nanmedian(colour)), float(np.median([d.area_m2 for d in dets]))


def box_fill(inst: Instance) -> float:
    """Share of the mask's box (inclusive) its pixels fill."""
    u0, v0, u1, v1 = inst.bbox()
    return len(inst.pixels) / float((u1 - u0 + 1) * (v1 - v0 + 1))


def track_fill(t: Tracklet, min_share_pct: float = 50.0) -> float:
    """Median box fill over the track's masks that pass eq. 9 (all of them when none does)."""
    dets = [d for d in t.detections if d.depth_share_pct > min_share_pct] or t.detections
    return float(np.median([box_fill(d.instance) for d in dets]))


def weed_score(colour_rel: float, area_m2: float, crop_area_m2: float,
               cfg: SubClassConfig) -> float:
    """s of the module doc; above ``cfg.threshold``: a weed."""
    return (colour_rel - 1.0) - cfg.area_weight * float(np.log(max(area_m2, 1e-9) / crop_area_m2))


@dataclass
class SubClassifier:
    """Decides the sub-class of counted plant tracks (module doc); ``decide`` sets each track's
    ``sub_class`` decision, which its ``majority("sub_class")`` then returns."""

    cfg: SubClassConfig = field(default_factory=SubClassConfig)
    crop_areas: list[float] = field(default_factory=list)
    crop_fills: list[float] = field(default_factory=list)

    def observe(self, tracks: list[Tracklet]) -> None:
        """Adds the areas and box fills of the tracks whose masks' vote says crop to the
        reference."""
        for t in tracks:
            if _plant(t) and t.vote("sub_class") == "crop":
                self.crop_areas.append(track_features(t)[1])
                self.crop_fills.append(track_fill(t))

    def decide(self, tracks: list[Tracklet]) -> list[Tracklet]:
        """Sets the sub-class of each plant track (when a reference and a colour exist);
        returns ``tracks``."""
        if len(self.crop_areas) < self.cfg.min_reference:
            return tracks
        ref = float(np.median(self.crop_areas))
        fill_ref = float(np.median(self.crop_fills))
        for t in tracks:
            if not _plant(t):
                continue
            colour, area = track_features(t)
            if np.isfinite(colour):
                weed = weed_score(colour, area, ref, self.cfg) > self.cfg.threshold or \
                    track_fill(t) > self.cfg.fill_ratio * fill_ref
                t.decided["sub_class"] = "weed" if weed else "crop"
        return tracks


def decide_run(tracks: list[Tracklet], cfg: SubClassConfig | None = None) -> list[Tracklet]:
    """A whole run's counted tracks, the reference taken over all of them (offline)."""
    c = SubClassifier(cfg or SubClassConfig())
    c.observe(tracks)
    return c.decide(tracks)


def _plant(t: Tracklet) -> bool:
    return t.majority("super_class") == PLANT
