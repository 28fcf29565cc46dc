"""Sweeps as data: experiments x methods x seeds x setting variants.

A :class:`Sweep` expands into :class:`RunSpec`\\ s, one per run, each with its
config and folder, ``<experiment>/<method>/<variant>/seed<k>``; a run that two
sweeps ask for is computed once. The paper's figures are named sweeps
(:data:`SWEEPS`); a sweep can also be a small TOML or JSON file::

    name = "my-students"
    experiments = ["cartpole"]
    methods = ["ours", "surprise"]
    seeds = [0, 1, 2]
    [[variants]]
    label = "track-1.8"
    changes = { student_env_kwargs = { x_limit = 1.8 } }
"""

from __future__ import annotations

import json
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from surprise_lib.core import checks
from surprise_lib.core.settings import flatten, nest
from surprise_lib.engine.config import METHODS, PAPER_SETTINGS, TeachingConfig
from surprise_lib.envs import EXPERIMENTS
from surprise_lib.experiments.sequential import Plan, plan_from_dict
from surprise_lib.learning.dynamics import AUTHORS_CODE_FIT, BOOK_MODEL

__all__ = [
    "ETA_GRID_EXPERIMENTS",
    "ETA_MULTIPLIERS",
    "SWEEPS",
    "RunSpec",
    "Sweep",
    "Variant",
    "eta_grid_values",
    "load_plans",
    "load_sweep",
]


@dataclass(frozen=True)
class Variant:
    """A named set of setting changes (dotted names, e.g. ``"teacher.trpo.max_kl"``).

    ``methods`` limits the variant to those methods (empty: every method of the
    sweep), so that one label can carry different changes for each method.
    """

    label: str = "default"
    changes: dict[str, Any] = field(default_factory=dict)
    methods: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        for method in self.methods:
            checks.one_of(f"variant {self.label!r}: method", method, METHODS)
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._=,+-]{0,99}", self.label):
            raise ValueError(
                f"variant label must be 1-100 letters, digits or ._=,+- (a folder name), "
                f"got {self.label!r}"
            )


@dataclass(frozen=True)
class RunSpec:
    """One run of a sweep: its configuration and where its results go."""

    config: TeachingConfig
    variant: str = "default"
    changes: dict[str, Any] = field(default_factory=dict)
    snapshots: tuple[int, ...] = ()

    @property
    def path(self) -> Path:
        c = self.config
        return Path(c.experiment, c.method, self.variant, f"seed{c.seed}")


def _snapshot_epochs(name: str, value: Any, epochs: int) -> tuple[int, ...]:
    out = tuple(checks.integer(f"{name} entry", v, minimum=0) for v in value)
    if any(v > epochs for v in out):
        raise ValueError(f"{name} must lie in [0, {epochs}] (the run's epochs), got {out}")
    return tuple(sorted(set(out)))


@dataclass(frozen=True)
class Sweep:
    """experiments x methods x seeds x variants, with ``base`` changes for all.

    ``seeds_by_experiment`` overrides ``seeds`` for the experiments it names,
    and ``variants_by_experiment`` overrides ``variants`` the same way;
    ``snapshots`` are the epochs at which to save the Teacher's policy, per
    experiment (Fig. 3 replays them).
    """

    name: str
    experiments: tuple[str, ...]
    methods: tuple[str, ...]
    seeds: tuple[int, ...] = (0, 1, 2)
    variants: tuple[Variant, ...] = (Variant(),)
    base: dict[str, Any] = field(default_factory=dict)
    seeds_by_experiment: dict[str, tuple[int, ...]] = field(default_factory=dict)
    variants_by_experiment: dict[str, tuple[Variant, ...]] = field(default_factory=dict)
    snapshots: dict[str, tuple[int, ...]] = field(default_factory=dict)
    description: str = ""
    plan: Plan | None = None  # a pre-registered stopping rule (surprise_lib.experiments.sequential)

    def paths(self) -> set[str]:
        """The run folders of this sweep, relative to a results folder."""
        return {spec.path.as_posix() for spec in self.runs()}

    def runs(self, seeds: tuple[int, ...] | None = None) -> list[RunSpec]:
        """Every run, configurations built and checked (``seeds`` replaces the sweep's)."""
        for name in self.experiments:
            checks.one_of("experiment", name, EXPERIMENTS)
        for method in self.methods:
            checks.one_of("method", method, METHODS)
        specs = []
        for experiment in self.experiments:
            for method in self.methods:
                for variant in self.variants_by_experiment.get(experiment, self.variants):
                    if variant.methods and method not in variant.methods:
                        continue
                    run_seeds = seeds or self.seeds_by_experiment.get(experiment, self.seeds)
                    for seed in run_seeds:
                        changes = {**self.base, **variant.changes}
                        data = nest(
                            {**changes, "experiment": experiment, "method": method, "seed": seed}
                        )
                        try:
                            config = TeachingConfig.from_dict(data)
                        except ValueError as err:
                            raise ValueError(
                                f"sweep {self.name!r}, {experiment}/{method}/{variant.label}/"
                                f"seed {seed}: {err}"
                            ) from None
                        snaps = _snapshot_epochs(
                            "snapshots", self.snapshots.get(experiment, ()), config.epochs
                        )
                        specs.append(RunSpec(config, variant.label, changes, snaps))
        return specs


CLASSIC_SEEDS = tuple(range(10))
CHEETAH_SEEDS = tuple(range(5))
_SEEDS = {"halfcheetah": CHEETAH_SEEDS, "halfcheetah-headangle": CHEETAH_SEEDS}
# The authors' upright test for the cart-pole (Fidelity page), for both agents.
_RAW_ANGLE = {"teacher_env_kwargs": {"raw_angle": True}, "student_env_kwargs": {"raw_angle": True}}

# The authors' code's track for the cart-pole with identical agents (its
# Teacher's half-length, 2.4 m, where the paper's Teacher has 3.6 m).
_SHORT_TRACK = {"teacher_env_kwargs": {"x_limit": 2.4}, "student_env_kwargs": {"x_limit": 2.4}}

# VIME's sparser HalfCheetah (forward only, 0.01 s steps), which the paper cites,
# where the authors' code (and fig1) pays |x| > 5 at 0.05 s steps; both agents.
_VIME_REWARD = {
    "teacher_env_kwargs": {"forward_only": True, "frame_skip": 1},
    "student_env_kwargs": {"forward_only": True, "frame_skip": 1},
}

# The eta grid: each weight at 0 and at 0.1, 1, 3 and 10 times the paper's
# value for the task, so the paper's cell is on the grid and the grid spans it
# by an order of magnitude either way.
ETA_MULTIPLIERS = (0.0, 0.1, 1.0, 3.0, 10.0)
ETA_GRID_EXPERIMENTS = ("mountaincar-power", "cartpole-xlimit")


def eta_grid_values(experiment: str) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The grid's (eta0_T values, eta0_S values) for one experiment."""
    paper = PAPER_SETTINGS[EXPERIMENTS[checks.one_of("experiment", experiment, EXPERIMENTS)].env_id]

    def scale(value: float) -> tuple[float, ...]:
        return tuple(float(f"{m * value:.6g}") for m in ETA_MULTIPLIERS)

    return scale(paper.eta0_teacher), scale(paper.eta0_student)


def _eta_variants(experiment: str, prefix: str = "") -> tuple[Variant, ...]:
    """The grid's cells; a ``prefix`` (``engine,``) keeps another grid apart."""
    etas_t, etas_s = eta_grid_values(experiment)
    cells = [(t, s) for t in etas_t for s in etas_s]
    label = prefix + "eta0_teacher={:g},eta0_student={:g}"
    return tuple(
        Variant(label.format(t, s), {"eta0_teacher": t, "eta0_student": s}) for t, s in cells
    )


SWEEPS: dict[str, Sweep] = {
    s.name: s
    for s in (
        Sweep(
            "fig1",
            ("mountaincar", "cartpole", "halfcheetah"),
            ("ours", "surprise", "trpo", "ppo"),
            CLASSIC_SEEDS,
            seeds_by_experiment=_SEEDS,
            description="Fig. 1: identical Teacher and Student",
        ),
        Sweep(
            "fig2",
            ("mountaincar-power", "cartpole-xlimit", "cartpole-polemass", "halfcheetah-headangle"),
            ("ours", "surprise"),
            CLASSIC_SEEDS,
            seeds_by_experiment=_SEEDS,
            snapshots={"mountaincar-power": (0, 100, 200)},
            description="Fig. 2 (and Fig. 3's runs): heterogeneous Students",
        ),
        Sweep(
            "fig3",
            ("mountaincar-power",),
            ("ours", "surprise"),
            CLASSIC_SEEDS,
            snapshots={"mountaincar-power": (0, 100, 200)},
            description="Fig. 3: what the Teacher demonstrates (the runs of Fig. 2)",
        ),
        Sweep(
            "fig4",
            ("halfcheetah-headangle",),
            ("ours",),
            CHEETAH_SEEDS,
            variants=(Variant("eta0_student=0.005", {"eta0_student": 0.005}),),
            description="Fig. 4: a larger Student-surprise weight (0.001 is fig2's)",
        ),
        Sweep(
            "model-fidelity",
            ("mountaincar-power",),
            ("ours", "surprise"),
            CLASSIC_SEEDS,
            variants=(
                Variant(),
                Variant("book-model", {"dynamics": BOOK_MODEL.to_dict()}),
                Variant("authors-fit", {"dynamics": AUTHORS_CODE_FIT.to_dict()}),
            ),
            snapshots={"mountaincar-power": (0, 100, 200)},
            description=(
                "the authors' dynamics model against the book's sharper one, "
                "and fitted on the authors' code's schedule"
            ),
        ),
        Sweep(
            "cartpole-angle",
            ("cartpole",),
            ("ours", "surprise", "trpo"),
            CLASSIC_SEEDS,
            variants=(Variant(), Variant("raw-angle", _RAW_ANGLE)),
            description="the cart-pole's upright test on the wrapped angle against the raw one",
        ),
        Sweep(
            "cartpole-track",
            ("cartpole",),
            ("ours", "trpo", "ppo"),
            CLASSIC_SEEDS,
            variants=(Variant(), Variant("track-2.4", _SHORT_TRACK)),
            description="the cart-pole with identical agents on the 3.6 m track against 2.4 m",
        ),
        Sweep(
            "halfcheetah-reward",
            ("halfcheetah",),
            ("ours", "surprise", "trpo", "ppo"),
            CHEETAH_SEEDS,
            variants=(Variant(), Variant("vime-reward", _VIME_REWARD)),
            description="HalfCheetah with identical agents on the code's reward against VIME's",
        ),
        Sweep(
            "eta-grid",
            ETA_GRID_EXPERIMENTS,
            ("ours",),
            (0, 1, 2),
            variants_by_experiment={e: _eta_variants(e) for e in ETA_GRID_EXPERIMENTS},
            description="the two surprise weights on a grid (chapter 11)",
        ),
        Sweep(
            "eta-grid-engine",
            ETA_GRID_EXPERIMENTS,
            ("ours",),
            tuple(range(10)),
            variants_by_experiment={e: _eta_variants(e, "engine,") for e in ETA_GRID_EXPERIMENTS},
            description="the eta grid at 10 seeds a cell, on the one engine (chapter 11)",
        ),
        Sweep(
            "smoke",
            ("mountaincar-power", "cartpole-xlimit"),
            ("ours", "trpo"),
            (0, 1),
            # Its own label: the tiny runs must never land in a figure's folders.
            variants=(Variant("smoke"),),
            base={"epochs": 3, "batch_size": 200},
            description="tiny runs that check the runner end to end in seconds",
        ),
    )
}


def load_plans(folder: str | Path) -> list[Plan]:
    """The plans of the sweep files in ``folder`` (those with a ``[plan]`` table)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"no plans folder {folder}")
    sweeps = [load_sweep(str(p)) for p in sorted(folder.glob("*.toml"))]
    return [s.plan for s in sweeps if s.plan is not None]


def load_sweep(name_or_file: str) -> Sweep:
    """A named sweep of :data:`SWEEPS`, or one read from a ``.toml`` / ``.json`` file."""
    if name_or_file in SWEEPS:
        return SWEEPS[name_or_file]
    path = Path(name_or_file)
    if path.suffix not in (".toml", ".json") or not path.is_file():
        raise ValueError(
            f"sweep must be one of {', '.join(SWEEPS)} or a .toml/.json file; got {name_or_file!r}"
        )
    try:
        data = (
            tomllib.loads(path.read_text())
            if path.suffix == ".toml"
            else json.loads(path.read_text())
        )
    except (tomllib.TOMLDecodeError, json.JSONDecodeError) as err:
        raise ValueError(f"{path}: not valid {path.suffix[1:].upper()} ({err})") from None
    return sweep_from_dict(data, str(path))


def sweep_from_dict(data: dict[str, Any], source: str = "sweep") -> Sweep:
    """A :class:`Sweep` from a sweep file's data (every field of :class:`Sweep`,
    variants and changes as tables of dotted or nested setting names)."""
    allowed = {
        "name", "experiments", "methods", "seeds", "variants", "base", "seeds_by_experiment",
        "variants_by_experiment", "snapshots", "description", "plan",
    }  # fmt: skip
    unknown = sorted(set(data) - allowed)
    if unknown:
        raise ValueError(
            f"{source}: unknown key(s) {', '.join(unknown)}; allowed: {sorted(allowed)}"
        )
    for key in ("name", "experiments", "methods"):
        if key not in data:
            raise ValueError(f"{source}: missing key {key!r}")
    by_experiment = data.get("variants_by_experiment", {})
    if not isinstance(by_experiment, dict):
        raise ValueError(f"{source}: variants_by_experiment must be a table of variant lists")
    plan = None
    if "plan" in data:
        if len(data["experiments"]) != 1:
            raise ValueError(f"{source}: a sweep with a plan has exactly one experiment")
        variants = _variants(data.get("variants", [{}]), f"{source}: variants")
        ran = frozenset(
            (m, v.label)
            for m in data["methods"]
            for v in variants
            if not v.methods or m in v.methods
        )
        plan = plan_from_dict(
            data["plan"], data["experiments"][0], source, str(data.get("name", "")), ran
        )
    seeds = tuple(range(plan.max_seeds)) if plan else (0, 1, 2)
    return Sweep(
        name=str(data["name"]),
        experiments=tuple(data["experiments"]),
        methods=tuple(data["methods"]),
        seeds=tuple(data.get("seeds", seeds)),
        plan=plan,
        variants=_variants(data.get("variants", [{}]), f"{source}: variants"),
        variants_by_experiment={
            k: _variants(v, f"{source}: variants_by_experiment.{k}")
            for k, v in by_experiment.items()
        },
        base=flatten(data.get("base", {})),
        seeds_by_experiment={k: tuple(v) for k, v in data.get("seeds_by_experiment", {}).items()},
        snapshots={k: tuple(v) for k, v in data.get("snapshots", {}).items()},
        description=str(data.get("description", "")),
    )


def _variants(entries: Any, where: str) -> tuple[Variant, ...]:
    if not isinstance(entries, list):
        raise ValueError(f"{where} must be a list of tables of label and changes")
    variants = []
    for i, v in enumerate(entries):
        if not isinstance(v, dict) or set(v) - {"label", "changes", "methods"}:
            raise ValueError(f"{where}[{i}] must be a table of label, changes and methods")
        methods = v.get("methods", [])
        if not isinstance(methods, list):
            raise ValueError(f"{where}[{i}].methods must be a list of methods; got {methods!r}")
        variants.append(
            Variant(v.get("label", "default"), flatten(v.get("changes", {})), tuple(methods))
        )
    for i, v in enumerate(variants):
        for w in variants[:i]:
            if v.label == w.label and (
                not v.methods or not w.methods or set(v.methods) & set(w.methods)
            ):
                raise ValueError(
                    f"{where}: label {v.label!r} is given twice for the same method; "
                    "one label may repeat only with disjoint methods"
                )
    return tuple(variants)
