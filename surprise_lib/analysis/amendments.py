"""The plans' one change of rule, read both ways.

The plans were registered in commit 5edce70; commit d2cc24e changed their
decision rule 33 minutes later, before any look (``plans/README.md``). These
functions show what existed at that moment and which verdicts the change
decides: :func:`surprise_lib.analysis.verdicts.claims` reads the plans either way
(``rule=``).
"""

from __future__ import annotations

import pandas as pd

from surprise_lib.analysis.report import _p, _stage

__all__ = ["AMENDED_AT", "rule_readings", "runs_at"]

#: When the amending commit d2cc24e was made (UTC).
AMENDED_AT = "2026-12-18T06:41:31Z"


def rule_readings(amended: pd.DataFrame, registered: pd.DataFrame) -> pd.DataFrame:
    """The rows of two :func:`claims` tables, read under the amended rule and
    under the rule as first registered (``rule=``), whose verdict, stage or
    seeds differ: per row the stage, seeds, the p-values and level of each
    reading and its verdict. Empty when the rule changes nothing."""
    keys = ["claim", "task", "who", "arm_a", "arm_b"]
    both = amended.merge(registered, on=keys, suffixes=(" amended", " registered"))
    differs = (
        (both["verdict amended"] != both["verdict registered"])
        | (both["stage amended"] != both["stage registered"])
        | (both["n_a amended"] != both["n_a registered"])
    )
    both = both[differs]
    out = {"comparison": both.claim + ", " + both.task + ", " + both.who}
    for reading in ("registered", "amended"):
        out[f"as {reading}: stage (level)"] = [
            _stage(s, lv) for s, lv in zip(both[f"stage {reading}"], both[f"level {reading}"],
                                           strict=True)
        ]  # fmt: skip
        out[f"as {reading}: verdict"] = both[f"verdict {reading}"]
    table = pd.DataFrame(out)
    table.insert(1, "Welch p", both["p_welch amended"].map(_p))
    table.insert(2, "TOST p", both["p_tost amended"].map(_p))
    return table.reset_index(drop=True)


def runs_at(finished: pd.DataFrame, when: str, plans) -> pd.DataFrame:
    """Per plan, the finished runs of its arms that existed at the time
    ``when`` (ISO 8601, UTC) by their manifests' end times, split into the
    plan's first stage and later stages: what a plan change at ``when`` could
    have seen. ``finished`` is :func:`finished_manifests`' table."""
    moment = pd.Timestamp(when)
    ended = pd.to_datetime(finished.updated, utc=True)
    rows = []
    for plan in plans:
        arms = {arm for test in plan.tests for arm in test.arms()}
        arm = pd.Series(list(zip(finished.method, finished.variant, strict=True)),
                        index=finished.index)  # fmt: skip
        mine = finished[(finished.experiment == plan.experiment) & arm.isin(arms)
                        & (ended <= moment)]  # fmt: skip
        first = mine.seed < plan.stages[0]
        later = mine[~first]
        rows.append({
            "plan": plan.name, "stage-1 runs": int(first.sum()),
            "later runs": len(later),
            "later runs, which": ", ".join(sorted(
                f"{m}/{v} seed {s}" for m, v, s in zip(later.method, later.variant,
                                                        later.seed, strict=True))),
        })  # fmt: skip
    return pd.DataFrame(rows)
