"""The tags one reader network hears: one per robot of a fleet (:class:`TagRadios`). ROS-free.

The radio environment is the site's: the shadowing field over the floor and the readers' biases
(:func:`~omniguide_core.localization.radio_environment.radio_channel_of` from the run's ``seed``)
are built once and shared by every tag. What a tag draws per reading is its own: each tag has its
own :class:`~omniguide_core.localization.reading_schedule.ReadingSchedule`, its own last stamp
(resends and late stamps), and an :class:`~omniguide_core.localization.radio.RssiEmulator` whose
generator is ``np.random.default_rng(tag seed)`` (its fast fading too, stream
[tag seed, FIELD_STREAM, FADING_SUBSTREAM]). So a tag's readings never depend on how the other
tags' stamps interleave, and tag 0 of seed s (tag seed s by default) draws exactly what the
one-tag emulator of seed s always drew.
"""
from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Optional, Sequence

import numpy as np

from omniguide_core.localization.radio import SENSITIVITY_DBM, RssiEmulator
from omniguide_core.localization.radio_environment import (
    FADING_SUBSTREAM,
    FIELD_STREAM,
    RadioEnvironment,
    radio_channel_of,
)
from omniguide_core.localization.reading_schedule import Outage, ReadingSchedule
from omniguide_core.localization.validation import LocalizationError

DEFAULT_TAG_SEED = -1          # tag k of a run of seed s: s + k
_NAMESPACE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*$")

NEW, RESEND, LATE = "new", "resend", "late"


def ground_truth_topic(tag: str) -> str:
    """The ground truth a tag rides on: the emulator's own namespace's ("sim/ground_truth",
    relative) for "", else that robot's namespace's ("/robot_1/sim/ground_truth")."""
    if tag == "":
        return "sim/ground_truth"
    return "/" + tag.strip("/") + "/sim/ground_truth"


def check_tags(tags: Sequence[str]) -> None:
    """ValueError unless ``tags`` are namespace names ("" = the emulator's own), none twice."""
    names = [str(t).strip("/") for t in tags]
    for tag, name in zip(tags, names):
        if tag != "" and not _NAMESPACE.match(name):
            raise ValueError(f"tag '{tag}' is not a namespace name (e.g. robot_1), nor '' (the emulator's own)")
    if len(set(names)) != len(names):
        raise ValueError(f"a tag is named twice in {list(tags)}")


def check_tag_seeds(seeds: Sequence[int]) -> None:
    """ValueError unless every seed is >= 0 or -1 (the run's seed + the tag's index)."""
    bad = [s for s in seeds if s < DEFAULT_TAG_SEED]
    if bad:
        raise ValueError(f"tag seeds must be >= 0 or -1 (the run's seed + the tag's index), got {list(seeds)}")


def tag_seeds_of(seed: int, tags: int, tag_seeds: Sequence[int]) -> list[int]:
    """Each tag's seed: one value per tag, or one for all; -1 = ``seed`` + the tag's index."""
    seeds = list(tag_seeds)
    if len(seeds) == 1 and tags > 1:
        if seeds[0] != DEFAULT_TAG_SEED:
            raise LocalizationError(f"tag_seeds {seeds} for {tags} tags: give one seed per tag, or [-1]")
        seeds = seeds * tags
    if len(seeds) != tags:
        raise LocalizationError(f"tag_seeds has {len(seeds)} seeds for {tags} tags")
    try:
        check_tag_seeds(seeds)
    except ValueError as exc:
        raise LocalizationError(str(exc)) from exc
    return [seed + k if s == DEFAULT_TAG_SEED else int(s) for k, s in enumerate(seeds)]


@dataclass
class TagStep:
    """What one ground-truth stamp of a tag gave: ``kind`` NEW, RESEND (the last stamp again: its
    readings were drawn) or LATE (older than the last: ignored); for NEW, ``due`` readers and
    the ``readings`` [(reader index, integer dBm)] of those that reported."""

    kind: str
    due: int = 0
    readings: list[tuple[int, float]] = field(default_factory=list)

    @property
    def missing(self) -> int:
        return self.due - len(self.readings)


class TagRadio:
    """One tag: its index (the tag_id of its readings), name, seed, schedule and emulator."""

    def __init__(self, index: int, name: str, seed: int, schedule: ReadingSchedule, emulator: RssiEmulator,
                 tag_height: float) -> None:
        self.index, self.name, self.seed = index, name, seed
        self.schedule, self.emulator = schedule, emulator
        self.tag_height = float(tag_height)
        self.last_stamp: Optional[float] = None

    @property
    def topic(self) -> str:
        return ground_truth_topic(self.name)

    def step(self, stamp: float, xy: Sequence[float]) -> TagStep:
        """The readings of the tag at (x, y) at ``stamp`` (sim time), each period drawn once."""
        if self.last_stamp is not None and stamp <= self.last_stamp:
            return TagStep(RESEND if stamp == self.last_stamp else LATE)
        self.last_stamp = stamp
        due = self.schedule.due(stamp)
        if not due:
            return TagStep(NEW)
        samples = self.emulator.sample([xy[0], xy[1], self.tag_height])
        return TagStep(NEW, len(due), [(i, float(samples[i][1])) for i in due if samples[i][1] is not None])


class TagRadios:
    """Every tag of one reader network, on one shared radio environment (module docstring).

    ``environment`` is the site's (None: ideal, shadowing independent per reading); each tag's
    emulator sees it through a view sharing its fields and biases (the same objects) with that
    tag's own fast-fading generator. ``shadowing_db`` is what is left per reading after the
    fields (radio_channel_of's first value)."""

    def __init__(self, readers, A, n, *, tags: Sequence[str] = ("",), tag_seeds: Sequence[int] = (DEFAULT_TAG_SEED,),
                 seed: int = 0, rates_hz: Sequence[float], stagger: bool = True, outages: Sequence[Outage] = (),
                 tag_height: float = 1.0, shadowing_db: float = 4.0, sensitivity_dbm: float = SENSITIVITY_DBM,
                 dropout_prob: float = 0.0, outlier_prob: float = 0.0, outlier_db: float = 20.0,
                 correlation_m: float = 0.0, fast_fading_db: float = 0.0, bias_db: Sequence[float] = (0.0,)) -> None:
        tags = list(tags)
        if not tags:
            raise LocalizationError("no tags: give at least one ('' = the robot of the emulator's own namespace)")
        try:
            check_tags(tags)
        except ValueError as exc:
            raise LocalizationError(str(exc)) from exc
        seeds = tag_seeds_of(seed, len(tags), tag_seeds)
        m = len(readers)
        # The site, once: radio_channel_of draws the fields from [seed, 4, i] and consumes no
        # generator of a tag.
        self.shadowing_db, self.environment = radio_channel_of(shadowing_db, m, seed, correlation_m,
                                                               fast_fading_db, bias_db)
        self.tags: list[TagRadio] = []
        for k, (name, tag_seed) in enumerate(zip(tags, seeds)):
            emulator = RssiEmulator(readers, A, n, shadowing_db=self.shadowing_db, sensitivity_dbm=sensitivity_dbm,
                                    dropout_prob=dropout_prob, outlier_prob=outlier_prob, outlier_db=outlier_db,
                                    rng=np.random.default_rng(tag_seed), environment=self._view(tag_seed))
            schedule = ReadingSchedule(rates_hz, stagger, outages)
            self.tags.append(TagRadio(k, name, tag_seed, schedule, emulator, tag_height))

    def _view(self, tag_seed: int) -> Optional[RadioEnvironment]:
        """The site's environment with the tag's own fast fading (for the run's seed: the very
        generator radio_channel_of would have made)."""
        site = self.environment
        if site is None:
            return None
        return RadioEnvironment(site.fields, site.bias_db, site.fast_fading_db,
                                np.random.default_rng([tag_seed, FIELD_STREAM, FADING_SUBSTREAM]))

    def __len__(self) -> int:
        return len(self.tags)

    def __iter__(self):
        return iter(self.tags)

    def __getitem__(self, k: int) -> TagRadio:
        return self.tags[k]
