"""The line and band a learning curve draws over seeds, one kind per quantity.

:func:`smooth_runs` first smooths each run's curve on its own, if asked;
:func:`band` then summarises the rows (seeds) that share each ``x`` (an epoch) as
a centre and a band: a standard error (``"sem"``, the default), quantiles, a
standard deviation, a Wilson interval for a task that is either solved or
not, or no band at all (:data:`BANDS`). Every band is clipped to the
quantity's range, so a 0/100 return never shows a band below 0 or above 100.
:func:`surprise_lib.chapters.plots.learning_curves` draws what it returns, titled with
:data:`BAND_WORDS`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from surprise_lib.core import checks

__all__ = ["BANDS", "BAND_WORDS", "band", "mean_std", "smooth_runs"]

#: The bands :func:`band` (and so :func:`~surprise_lib.chapters.plots.learning_curves`) can draw.
BANDS = ("sem", "quantile", "std", "wilson", "none")
#: What each band shows, in words (a learning curve's default title).
BAND_WORDS = {
    "sem": "mean ± standard error over seeds",
    "quantile": "median and 25th–75th percentiles over seeds",
    "std": "mean ± std over seeds",
    "wilson": "share of seeds, Wilson 95 % interval",
    "none": "mean over seeds",
}


def mean_std(data: pd.DataFrame, y: str, x: str = "epoch") -> pd.DataFrame:
    """Mean and standard deviation of ``y`` over the rows sharing each ``x``.

    The table behind the ``"sem"``, ``"std"`` and ``"none"`` bands: index
    ``x``, columns ``mean``, ``std`` (pandas' sample standard deviation, 0
    where a single seed is present) and ``n``, the number of non-missing values.
    """
    stats = data.groupby(x)[y].agg(["mean", "std", "count"])
    return stats.rename(columns={"count": "n"}).fillna({"std": 0.0})


def smooth_runs(
    data: pd.DataFrame,
    columns: Sequence[str],
    smooth: int,
    *,
    x: str = "epoch",
    group: str | None = None,
) -> pd.DataFrame:
    """``data`` with each run's ``columns`` replaced by their trailing moving
    average over ``smooth`` rows (fewer at the start), in ``x`` order.

    A run is a distinct value of whichever of ``run``, ``experiment``,
    ``method``, ``variant``, ``seed`` and ``group`` the table has; smoothing
    run by run keeps a window from reaching across seeds. The rows keep their
    order, under a fresh 0..n-1 index.
    """
    columns = list(columns)
    keys = ("run", "experiment", "method", "variant", "seed", group)
    runs = list(dict.fromkeys(k for k in keys if k is not None and k in data))
    data = data.reset_index(drop=True)  # the rows keep their order, hence the groups'
    ordered = data.sort_values([*runs, x])
    window = ordered.groupby(runs, sort=False)[columns].rolling(smooth, min_periods=1)
    means = window.mean()
    for c in columns:
        data.loc[ordered.index, c] = means[c].to_numpy()
    return data


def band(
    rows: pd.DataFrame,
    y: str,
    x: str = "epoch",
    kind: str = "sem",
    limits: tuple[float | None, float | None] | None = None,
) -> pd.DataFrame:
    """The line and band :func:`~surprise_lib.chapters.plots.learning_curves` draws for
    ``y`` over the rows sharing each ``x``: index ``x``, columns ``centre``,
    ``low``, ``high``.

    ``kind``: ``"sem"`` mean ± one standard error (std / sqrt(n));
    ``"quantile"`` the median and the 25th to 75th percentiles; ``"std"`` mean
    ± one standard deviation; ``"wilson"`` for a task that is either solved
    or not (MountainCar's 0 or 100): the share of rows (seeds) at each ``x``
    whose ``y`` is above 0, with its Wilson 95 % interval; ``"none"`` the mean
    alone. The band is clipped to ``limits`` (default: the smallest and
    largest value of ``y`` in ``rows``, so a 0/100 return never shows a band
    below 0 or above 100).
    """
    kind = checks.one_of("band", kind, BANDS)
    if kind == "wilson":
        # A share of seeds lies in [0, 1] by construction: nothing to clip.
        return _wilson(rows, y, x)
    if kind == "quantile":
        stats = rows.groupby(x)[y]
        centre, low, high = stats.median(), stats.quantile(0.25), stats.quantile(0.75)
    else:
        centre, spread = _mean_spread(rows, y, x, kind)
        low, high = centre - spread, centre + spread
    if limits is None:
        limits = (rows[y].min(), rows[y].max())
    low, high = low.clip(lower=limits[0], upper=limits[1]), high.clip(limits[0], limits[1])
    return pd.DataFrame({"centre": centre, "low": low, "high": high})


def _wilson(rows: pd.DataFrame, y: str, x: str) -> pd.DataFrame:
    """The share of rows at each ``x`` whose ``y`` is above 0 (a seed that
    reached the goal) with its Wilson 95 % interval."""
    from surprise_lib.analysis.verdicts import wilson_interval

    data = rows[[x, y]].dropna()
    hits = (data[y] > 0).groupby(data[x]).agg(["sum", "size"])
    out = [(k / n, *wilson_interval(int(k), int(n))) for k, n in hits.to_numpy()]
    return pd.DataFrame(out, index=hits.index, columns=["centre", "low", "high"])


def _mean_spread(rows: pd.DataFrame, y: str, x: str, kind: str) -> tuple[pd.Series, pd.Series]:
    """The mean at each ``x`` and the band's half-width around it for
    ``kind`` "sem", "std" or "none" (zero)."""
    table = mean_std(rows, y, x)
    spread = {
        # clip: an epoch where every seed is missing (n = 0) gets no band, not 0/0.
        "sem": table["std"] / np.sqrt(table["n"].clip(lower=1)),
        "std": table["std"],
        "none": 0.0 * table["std"],
    }[kind]
    return table["mean"], spread
