"""Vectorised rollups against a bucket-by-bucket brute force, and their exact combination."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from backend.ingest.rollup import IncrementalRollups, coarsen, rollup, rollups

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


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 3599), st.integers(1, 4000), st.integers(1, 3), st.sampled_from([0.0, 0.05, 0.6]),
       st.integers(0, 2**32 - 1))
def test_regular_sampling_fast_path_equals_brute_force(offset_s, n, p, nan_fraction, seed):
    """1 Hz samples from any second of an hour: ragged first and last buckets around regular
    ones (the reshape path), with missing values, also as the last sample of a bucket."""
    rng = np.random.default_rng(seed)
    t = (1_780_000_000 + offset_s + np.arange(n, dtype=np.int64)) * NS
    v = rng.normal(20, 5, (n, p))
    v[rng.random((n, p)) < nan_fraction] = np.nan
    for w in (60, 900, 3600):
        close(as_dict(rollup(t, v, width_s=w)), brute(t, v, w))


def pushed(t, v, cuts, *, max_tail_values=10**9):
    """Rollups of ``IncrementalRollups`` fed the batches ``t[cuts[i]:cuts[i+1]]``, per resolution."""
    acc = IncrementalRollups(max_tail_values=max_tail_values)
    bounds = [0, *cuts, t.size]
    out = {"1m": {}, "15m": {}, "1h": {}}
    dup = False
    for k, (a, b) in enumerate(zip(bounds[:-1], bounds[1:])):
        for name, r in acc.push(t[a:b], v[a:b], final=k == len(bounds) - 2).items():
            d = as_dict(r)
            dup |= bool(d.keys() & out[name].keys())
            out[name].update(d)
    return out, acc.unique, dup


@settings(max_examples=60, deadline=None)
@given(samples(), st.lists(st.floats(0, 1), max_size=6))
def test_incremental_rollups_produce_every_bucket_once(data, fractions):
    """Any split into batches yields exactly the one-shot rollups, each bucket in one batch only."""
    t, v = data
    cuts = sorted({int(f * t.size) for f in fractions})
    out, unique, dup = pushed(t, v, cuts)
    assert unique and not dup
    for name, w in (("1m", 60), ("15m", 900), ("1h", 3600)):
        close(out[name], brute(t, v, w))


def test_incremental_rollups_hold_buckets_until_they_close():
    t = (3600 * 1000 + np.arange(7200, dtype=np.int64)) * NS  # two whole hours at 1 Hz
    v = np.ones((t.size, 1))
    acc = IncrementalRollups(max_tail_values=10**6)
    first = acc.push(t[:5430], v[:5430], final=False)  # 1 h 30 min 30 s
    assert first["1m"].bucket_ns.size == 90  # the open minute is carried
    assert first["1h"].bucket_ns.tolist() == [3600 * 1000 * NS] and first["1h"].n[0, 0] == 3600
    assert first["15m"].bucket_ns.size == 4  # the second hour's quarters wait for the hour
    last = acc.push(t[5430:], v[5430:], final=True)
    assert last["1m"].bucket_ns.size == 30 and last["15m"].bucket_ns.size == 4 and last["1h"].n[0, 0] == 3600


def test_incremental_rollups_report_when_a_bucket_repeats():
    """A late sample of a bucket already produced, and an open minute too large to carry, make
    ``unique`` False (the caller then merges with grouping); the rows still sum exactly."""
    t = np.arange(0, 600, dtype=np.int64) * NS
    v = np.arange(600, dtype=np.float64)[:, None]
    late = np.concatenate([t[:300], t[299:300] - 61 * NS, t[300:]])  # one sample back in a produced minute
    lv = np.concatenate([v[:300], v[:1], v[300:]])
    out, unique, dup = pushed(late, lv, [300])
    assert not unique and dup
    out, unique, dup = pushed(t, v, [150, 450], max_tail_values=10)
    assert not unique and dup
    acc = IncrementalRollups(max_tail_values=10)
    total = sum(int(r.n.sum()) for k in range(3) for name, r in
                acc.push(t[k * 200:(k + 1) * 200], v[k * 200:(k + 1) * 200], final=k == 2).items() if name == "1h")
    assert total == 600
