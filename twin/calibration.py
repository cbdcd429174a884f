"""Calibrating the twin's unknowns against a few discrete real outcomes: importance weights over an
ensemble's samples, their posterior predictive, leave-one-experiment-out scores and the next
round's samples (numpy / scipy; no I/O). The model and every choice: docs/calibration.md.

Notation: K samples (k = 0..K-1), cells c (an experiment and a method), C outcome classes.
``classes[c, k]`` is the twin's class of cell c in sample k (-1: the run is missing), ``y[c]`` the
observed (paper's) class (-1: not observed).

Likelihood of sample k, per cell set S (every term a log):
    label noise   p(y | theta, eps) = (1 - eps) 1[twin = y] + eps / (C - 1), eps ~ Beta(a, b)
                  integrated out over the n_k scored cells of S with m_k mismatches:
                  log B(a + m_k, b + n_k - m_k) - log B(a, b) - m_k log(C - 1)
    extra terms   ``extra[c, k]``: log-likelihoods of the continuous observations of cell c
                  (final error, duration), added over S.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.special import betaln, logsumexp

from twin.uncertainty import Z95

#: Beta prior of the label noise eps: mean 0.2 ("the twin is wrong in about one cell in five").
EPS_PRIOR = (1.0, 4.0)


# ---------------------------------------------------------------------------------- likelihood
def label_noise_loglik(classes, y, cells=None, C: int = 3, eps_prior=EPS_PRIOR) -> np.ndarray:
    """log p(y_S | theta_k) per sample k with the label noise eps integrated out (module docstring);
    ``cells``: the indices of S (default: all). A missing run or an unobserved cell is not scored."""
    classes = np.asarray(classes)
    y = np.asarray(y)
    idx = np.arange(len(y)) if cells is None else np.asarray(cells, int)
    if idx.size == 0:
        return np.zeros(classes.shape[1])
    cl, yy = classes[idx], y[idx][:, None]
    scored = (cl >= 0) & (yy >= 0)
    n = scored.sum(axis=0)
    m = (scored & (cl != yy)).sum(axis=0)
    a, b = eps_prior
    return betaln(a + m, b + n - m) - betaln(a, b) - m * math.log(C - 1)


def lognormal_loglik(t_obs: float, t_twin, sigma: float, floor: float) -> np.ndarray:
    """log N(log max(t_obs, floor); log max(t_twin, floor), sigma) - log max(t_obs, floor): the density of
    the observed final error given the twin's (log-normal, scale ``sigma`` in log units; both
    floored at ``floor``, the precision of the reported values)."""
    to = math.log(max(float(t_obs), floor))
    tt = np.log(np.maximum(np.asarray(t_twin, float), floor))
    return -0.5 * ((to - tt) / sigma) ** 2 - math.log(sigma * math.sqrt(2 * math.pi)) - to


def soft_at_least(x, threshold: float, scale: float, floor: float) -> np.ndarray:
    """log of floor + (1 - floor) Phi((x - threshold) / scale): a soft indicator of x >= threshold."""
    from scipy.stats import norm

    return np.log(floor + (1 - floor) * norm.cdf((np.asarray(x, float) - threshold) / scale))


# ---------------------------------------------------------------------------------- weights
def normalise(logw) -> np.ndarray:
    """Weights summing to 1 from log weights (all -inf: uniform)."""
    logw = np.asarray(logw, float)
    if not np.isfinite(logw).any():
        return np.full(logw.shape, 1.0 / logw.size)
    return np.exp(logw - logsumexp(logw))


def kish_ess(w) -> float:
    """Kish's effective sample size (sum w)^2 / sum w^2."""
    w = np.asarray(w, float)
    s2 = float((w * w).sum())
    return float(w.sum() ** 2 / s2) if s2 > 0 else 0.0


def predictive(classes_c, w, C: int = 3) -> np.ndarray:
    """P(class) of one cell under weights w over its samples (missing runs dropped, w renormalised)."""
    classes_c = np.asarray(classes_c)
    w = np.asarray(w, float)
    ok = classes_c >= 0
    if not ok.any() or w[ok].sum() <= 0:
        return np.full(C, 1.0 / C)
    wn = w[ok] / w[ok].sum()
    return np.bincount(classes_c[ok], weights=wn, minlength=C)[:C]


def weighted_wilson(p: float, n_eff: float, z: float = Z95) -> tuple[float, float]:
    """Wilson's interval of a proportion p with the effective sample size n_eff in place of n."""
    if n_eff <= 0:
        return 0.0, 1.0
    z2 = z * z
    den = 1.0 + z2 / n_eff
    centre = (p + z2 / (2 * n_eff)) / den
    half = z * math.sqrt(max(p * (1 - p), 0.0) / n_eff + z2 / (4 * n_eff * n_eff)) / den
    return max(0.0, centre - half), min(1.0, centre + half)


# ---------------------------------------------------------------------------------- scores
def smooth(p, n_eff: float) -> np.ndarray:
    """Jeffreys smoothing with the effective sample size: (n_eff p + 1/2) / (n_eff + C/2); keeps a
    zero probability finite, and leaves p nearly as it is when n_eff is large."""
    p = np.asarray(p, float)
    return (n_eff * p + 0.5) / (n_eff + 0.5 * p.size)


def log_score(p, y: int) -> float:
    """-log p(y) (lower is better)."""
    return float(-math.log(max(float(np.asarray(p)[y]), 1e-300)))


def brier(p, y: int) -> float:
    """Multi-class Brier score sum_j (p_j - 1[y = j])^2 (0 best, 2 worst)."""
    p = np.asarray(p, float)
    o = np.zeros(p.size)
    o[y] = 1.0
    return float(((p - o) ** 2).sum())


def climatology(y_other, C: int = 3) -> np.ndarray:
    """Base rates of the classes over observed outcomes ``y_other``, Jeffreys-smoothed."""
    y_other = np.asarray([v for v in y_other if v >= 0], int)
    counts = np.bincount(y_other, minlength=C)[:C].astype(float)
    return (counts + 0.5) / (counts.sum() + 0.5 * C)


def leave_one_out(classes, y, groups, extra=None, C: int = 3, eps_prior=EPS_PRIOR) -> list[dict]:
    """Leave one group (experiment) out: weights from the other groups' cells, the held-out cells
    predicted with them (each sample's own draws of the held-out experiment's unknowns: in a fixed
    ensemble, the held-out experiment's runs reweighted by the others' fit). Per held-out observed
    cell: {cell, group, y, p: {posterior, prior, climatology, uniform}, log_score: {...}, brier: {...},
    ess}; probabilities smoothed (:func:`smooth`, n_eff the ESS of the weights used; climatology is
    smoothed by its own counts) before scoring."""
    classes = np.asarray(classes)
    y = np.asarray(y)
    groups = np.asarray(groups)
    K = classes.shape[1]
    extra = np.zeros(classes.shape) if extra is None else np.asarray(extra, float)
    out = []
    for g in dict.fromkeys(groups.tolist()):
        held = np.flatnonzero(groups == g)
        rest = np.flatnonzero(groups != g)
        logw = label_noise_loglik(classes, y, rest, C, eps_prior) + extra[rest].sum(axis=0)
        w = normalise(logw)
        ess = kish_ess(w)
        clim = climatology(y[rest], C)
        for c in held:
            if y[c] < 0:
                continue
            n_runs = int((classes[c] >= 0).sum())
            p = {"posterior": smooth(predictive(classes[c], w, C), ess),
                 "prior": smooth(predictive(classes[c], np.full(K, 1.0 / K), C), n_runs),
                 "climatology": clim, "uniform": np.full(C, 1.0 / C)}
            out.append({"cell": int(c), "group": g, "y": int(y[c]), "ess": ess,
                        "p": {k: v.tolist() for k, v in p.items()},
                        "log_score": {k: log_score(v, y[c]) for k, v in p.items()},
                        "brier": {k: brier(v, y[c]) for k, v in p.items()}})
    return out


# ---------------------------------------------------------------------------------- rates (Table I)
def rate_pmf(conv, n, n_obs: int) -> np.ndarray:
    """[sample, y]: Binomial(y; n_obs, p_k) over y = 0..n_obs, p_k = (conv_k + 1/2) / (n_k + 1) the
    twin's Jeffreys-smoothed success rate of sample k (its conv_k of n_k runs): the chance that
    n_obs real runs give y successes if the real rate were the twin's."""
    from scipy.stats import binom

    p = (np.asarray(conv, float) + 0.5) / (np.asarray(n, float) + 1.0)
    return binom.pmf(np.arange(n_obs + 1)[None, :], n_obs, p[:, None])


def rate_loglik(y_obs, n_obs: int, conv, n) -> np.ndarray:
    """log p(y_obs | theta_k) per sample, summed over cells: ``y_obs[c]`` successes of ``n_obs``
    real runs per cell, ``conv[c, k]`` of ``n[c, k]`` twin runs (cells with no observation: y < 0)."""
    conv, n = np.asarray(conv), np.asarray(n)
    out = np.zeros(conv.shape[1])
    for c, y in enumerate(y_obs):
        if y >= 0:
            out += np.log(rate_pmf(conv[c], n[c], n_obs)[:, y])
    return out


def rate_leave_one_out(y_obs, n_obs: int, conv, n, groups) -> list[dict]:
    """Leave one group (a difficulty) out for rates: weights from the other groups' cells, each
    held-out cell's count predicted by the weighted mixture of its samples' binomials. Baselines:
    the prior ensemble (uniform weights), climatology (a binomial at the pooled rate of the other
    groups' observed counts, Jeffreys-smoothed) and uniform over 0..n_obs. Scores: -log p(y_obs) and
    the multi-class Brier over the n_obs + 1 counts."""
    y_obs, groups = np.asarray(y_obs), np.asarray(groups)
    conv, n = np.asarray(conv), np.asarray(n)
    K = conv.shape[1]
    out = []
    from scipy.stats import binom

    for g in dict.fromkeys(groups.tolist()):
        held = np.flatnonzero(groups == g)
        rest = np.flatnonzero(groups != g)
        yr = np.where(np.isin(np.arange(len(y_obs)), rest), y_obs, -1)
        w = normalise(rate_loglik(yr, n_obs, conv, n))
        ys = y_obs[rest][y_obs[rest] >= 0]
        p_clim = (ys.sum() + 0.5) / (n_obs * ys.size + 1.0)
        for c in held:
            if y_obs[c] < 0:
                continue
            pmf = rate_pmf(conv[c], n[c], n_obs)
            p = {"posterior": w @ pmf, "prior": np.full(K, 1.0 / K) @ pmf,
                 "climatology": binom.pmf(np.arange(n_obs + 1), n_obs, p_clim),
                 "uniform": np.full(n_obs + 1, 1.0 / (n_obs + 1))}
            out.append({"cell": int(c), "group": g, "y": int(y_obs[c]), "ess": kish_ess(w),
                        "p": {k: float(v[y_obs[c]]) for k, v in p.items()},
                        "mean_rate": {k: float((v * np.arange(n_obs + 1)).sum() / n_obs) for k, v in p.items()},
                        "log_score": {k: log_score(v, y_obs[c]) for k, v in p.items()},
                        "brier": {k: brier(v, y_obs[c]) for k, v in p.items()}})
    return out


# ---------------------------------------------------------------------------------- prior vs posterior
def kl_binned(bins, w, n_bins: int) -> float:
    """KL(posterior || prior) in nats over the bins of one unknown: ``bins[k]`` the bin of sample k,
    the prior the samples' unweighted bin frequencies, the posterior their weighted ones."""
    bins = np.asarray(bins, int)
    w = np.asarray(w, float)
    q = np.bincount(bins, minlength=n_bins)[:n_bins] / bins.size
    p = np.bincount(bins, weights=w / w.sum(), minlength=n_bins)[:n_bins]
    m = p > 0
    return float((p[m] * np.log(p[m] / q[m])).sum())


def weighted_mean_std(x, w) -> tuple[float, float]:
    x = np.asarray(x, float)
    w = np.asarray(w, float) / np.sum(w)
    mean = float((w * x).sum())
    return mean, float(math.sqrt(max(float((w * (x - mean) ** 2).sum()), 0.0)))


# ---------------------------------------------------------------------------------- rounds
def systematic_resample(w, n: int, rng: np.random.Generator) -> np.ndarray:
    """n indices drawn in proportion to w (systematic resampling: one uniform, n evenly spaced points)."""
    w = np.asarray(w, float)
    cdf = np.cumsum(w / w.sum())
    cdf[-1] = 1.0
    return np.searchsorted(cdf, (rng.random() + np.arange(n)) / n, side="right").clip(0, w.size - 1)


__all__ = ["label_noise_loglik", "lognormal_loglik", "soft_at_least", "normalise", "kish_ess", "predictive",
           "weighted_wilson", "smooth", "log_score", "brier", "climatology", "leave_one_out", "kl_binned",
           "weighted_mean_std", "systematic_resample", "rate_pmf", "rate_loglik", "rate_leave_one_out", "EPS_PRIOR"]
