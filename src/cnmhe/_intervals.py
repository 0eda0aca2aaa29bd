"""Confidence intervals for the mean of a positive metric over a few replications.

Every number this project averages over seeds or flights is positive and skewed to the right: an
RMSE, a maximum APE, a force RMSE. The textbook interval mean +- t s / sqrt(n) ignores that: with
two flights of force RMSE 2.9 and 10.4 mN it gives [-41.04, 54.37] mN, half of it impossible,
and on lognormal data it covers the mean less often than it claims (0.82 instead of 0.95 for
five draws of log-spread 1).

Here the values are modelled as lognormal, y = log x ~ N(mu, sigma^2), and the interval is the
modified Cox interval for the mean E[x] = exp(mu + sigma^2 / 2) (Olsson 2005, "Confidence
intervals for the mean of a log-normal distribution", J. Stat. Educ. 13(1)):

    exp( ybar + s^2 / 2  -+  t_{(1 + c) / 2, n - 1} sqrt( s^2 / n + s^4 / (2 (n - 1)) ) )

with ybar, s^2 the mean and variance (ddof 1) of y. Why this one:
  * both ends are positive for any data, and the interval is skewed like the metric;
  * it is an interval for the arithmetic mean, the number the tables print (a plain t-interval
    on log x would be one for the geometric mean, which is smaller);
  * for a small spread (seeds that agree to a few percent, the usual case) s is about the
    coefficient of variation and the interval about mean (1 -+ t s / sqrt(n)): the familiar
    Student-t interval;
  * a bootstrap needs more values than we have: two or three seeds give three to ten distinct
    resamples, and a percentile bootstrap of n = 3 covers 0.70-0.76 instead of 0.95 (n = 5:
    0.80-0.83) on lognormal data of log-spread 0.1-0.5.
Its simulated coverage on lognormal data is 0.93-0.96 for n = 3 ... 20 and sigma <= 1 (see the
tests). The point estimate stays the sample mean.

With fewer than FEW_FOR_INTERVAL values an interval says next to nothing (t_{0.975, 1} = 12.7;
2.91 and 10.42 mN give [0.00, 454067] mN): `format_mean_interval` then prints the mean with a
warning instead of the interval; `mean_interval` still returns it, for whoever wants it.
"""

from __future__ import annotations

import math

import numpy as np

# Below this many values a table prints the mean and a warning, no interval (n = 2: t = 12.7).
FEW_FOR_INTERVAL = 3


def mean_interval(values, confidence: float = 0.95) -> tuple[float, float, float]:
    """(mean, lo, hi): the sample mean of positive values and the modified Cox interval of the
    lognormal mean (see the module docstring).

    Args:
        values: the per-replication values (> 0; None and non-finite values are left out).
        confidence: two-sided level in (0, 1).
    Returns:
        mean: the arithmetic mean (NaN for no value);
        lo, hi: the interval, 0 <= lo <= hi (0 and inf only by floating-point underflow and
            overflow: two values more than five decades apart; NaN for fewer than two values:
            no spread to estimate); all values equal give lo = hi = that value.
    Raises:
        ValueError: confidence outside (0, 1), or a value <= 0 (not a positive metric).
    """
    if not 0 < confidence < 1:
        raise ValueError(f"confidence = {confidence!r}; allowed: a number in (0, 1)")
    x = np.asarray([v for v in values if v is not None and math.isfinite(v)], float)
    if x.size == 0:
        return math.nan, math.nan, math.nan
    if np.any(x <= 0):
        bad = float(x[np.argmax(x <= 0)])
        raise ValueError(f"mean_interval: value {bad!r} <= 0; the interval is for positive "
                         "metrics (RMSE, maximum error)")
    m = float(x.mean())
    if x.size < 2:
        return m, math.nan, math.nan
    n = x.size
    y = np.log(x)
    s2 = float(y.var(ddof=1))
    centre = float(y.mean()) + s2 / 2
    from scipy import stats  # here, not at import: scipy.stats takes a second to load

    half = float(stats.t.ppf(0.5 + confidence / 2, n - 1)) * math.sqrt(s2 / n
                                                                       + s2**2 / (2 * (n - 1)))
    # Two values five decades apart overflow exp: the interval is then [0, inf).
    exp = lambda v: math.exp(v) if v < 709.0 else math.inf
    return m, exp(centre - half), exp(centre + half)


def few_for_interval(n: int) -> bool:
    """True when n values are too few for an interval to say anything (n < FEW_FOR_INTERVAL)."""
    return n < FEW_FOR_INTERVAL


def few_note(n: int, short: bool = False) -> str:
    """The warning a table prints next to a mean of n values ('' when n is enough); `short` for
    a table cell whose caption explains it ('n = 2: too few')."""
    if n >= FEW_FOR_INTERVAL:
        return ""
    if short:
        return f"n = {n}: too few"
    return f"n = {n} < {FEW_FOR_INTERVAL}: too few for a useful interval"


FEW_CAPTION = (f"Cells marked 'too few' rest on fewer than {FEW_FOR_INTERVAL} values: their "
               "interval is too wide to say anything and is not printed.")


def format_mean_interval(mean: float, lo: float, hi: float, n: int, digits: int = 3,
                         scale: float = 1.0, short: bool = False) -> str:
    """'0.231 [0.201, 0.265]'; '0.231 (n = 2 < 3: too few for a useful interval)' (the
    interval is left out: it says nothing); '—' for no value.

    Args:
        mean, lo, hi: from `mean_interval`. n: the number of values behind them.
        digits: decimals. scale: factor applied before printing (1e3 for N -> mN).
        short: the short small-n warning (see `few_note`).
    """
    if n == 0 or not math.isfinite(mean):
        return "—"
    f = lambda v: f"{scale * v:.{digits}f}"
    note = few_note(n, short)
    if note:  # two values give [0.00, 454066.92] mN for 2.91 and 10.42: not worth printing
        return f"{f(mean)} ({note})"
    return f"{f(mean)} [{f(lo)}, {f(hi)}]"
