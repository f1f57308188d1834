"""Vectorised rollups against a bucket-by-bucket brute force, and their exact combination."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.ingest.rollup import coarsen, rollup, rollups

NS = 10**9


@st.composite
def samples(draw):
    n = draw(st.integers(0, 300))
    p = draw(st.integers(1, 4))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    t0 = draw(st.integers(0, 10**6)) * NS
    steps = rng.choice([0, 1, 7, 59, 61, 1000], size=n) * NS  # equal times, gaps, bucket crossings
    t = t0 + np.cumsum(steps).astype(np.int64)
    v = rng.normal(20, 5, (n, p))
    v[rng.random((n, p)) < draw(st.sampled_from([0.0, 0.2, 0.9]))] = np.nan
    return t, v


def brute(t, v, width_s):
    out = {}
    for i in range(t.size):
        b = (t[i] // (width_s * NS)) * width_s * NS
        for j in range(v.shape[1]):
            x = v[i, j]
            if np.isnan(x):
                continue
            n, lo, hi, s, s2, last, lt = out.get((b, j), (0, np.inf, -np.inf, 0.0, 0.0, None, -1))
            out[(b, j)] = (n + 1, min(lo, x), max(hi, x), s + x, s2 + x * x, x, int(t[i]))
    return out


def as_dict(r):
    out = {}
    for k in range(r.bucket_ns.size):
        for j in range(r.n.shape[1]):
            if r.n[k, j]:
                out[(int(r.bucket_ns[k]), j)] = (int(r.n[k, j]), r.vmin[k, j], r.vmax[k, j], r.vsum[k, j],
                                                  r.vsumsq[k, j], r.last_value[k, j], int(r.last_t_ns[k, j]))
    return out


def close(a, b):
    assert a.keys() == b.keys()
    for k in a:
        x, y = a[k], b[k]
        assert (x[0], x[1], x[2], x[5], x[6]) == (y[0], y[1], y[2], y[5], y[6]), k
        np.testing.assert_allclose([x[3], x[4]], [y[3], y[4]], rtol=1e-12)


@settings(max_examples=60, deadline=None)
@given(samples())
def test_rollup_equals_brute_force(data):
    t, v = data
    for w in (60, 900, 3600):
        close(as_dict(rollup(t, v, width_s=w)), brute(t, v, w))


@settings(max_examples=60, deadline=None)
@given(samples())
def test_coarsened_rollups_equal_direct_rollups(data):
    t, v = data
    r = rollups(t, v)
    close(as_dict(r["15m"]), as_dict(rollup(t, v, width_s=900)))
    close(as_dict(coarsen(r["1m"], width_s=3600)), as_dict(rollup(t, v, width_s=3600)))


def test_all_missing_bucket_has_no_cells():
    t = np.array([0, 1, 2], dtype=np.int64) * NS
    v = np.array([[np.nan, 1.0], [np.nan, 2.0], [np.nan, np.nan]])
    r = rollup(t, v, width_s=60)
    assert r.n.tolist() == [[0, 2]]
    assert r.last_value[0, 1] == 2.0 and r.last_t_ns[0, 1] == 1 * NS and r.last_t_ns[0, 0] == -1
