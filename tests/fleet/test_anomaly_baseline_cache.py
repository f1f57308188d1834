"""The detectors' baseline cache (fleet.anomaly.baseline): cached and uncached scoring give the
same detections, and a changed baseline (another window, changed values, other points) is never
served from the cache (conftest: the pre-sizing vertical farm, 2.5 baseline days)."""

from __future__ import annotations

from fleet.anomaly.baseline import BaselineCache, fingerprint
from fleet.anomaly.detect import detect_facility, detect_zone
from fleet.anomaly.model import slice_time
from fleet.anomaly.types import ZoneMinutes

NS_H = 3600 * 10**9


def _same(a, b) -> bool:
    # Detection evidence may hold NaN (a slope of a one-minute run), and NaN != NaN: compare reprs
    return repr(a) == repr(b)


def test_cached_and_uncached_scoring_give_identical_detections(vertical):
    cache = BaselineCache()
    fresh = detect_facility(vertical.faulty_eval, None, vertical.baseline, cache=None)
    first = detect_facility(vertical.faulty_eval, None, vertical.baseline, cache=cache)
    n = len(vertical.faulty_eval)
    assert (cache.misses, cache.hits, len(cache)) == (n, 0, n)
    again = detect_facility(vertical.faulty_eval, None, vertical.baseline, cache=cache)
    assert (cache.misses, cache.hits) == (n, n)  # the second call derived nothing
    assert fresh and _same(fresh, first) and _same(fresh, again)
    # a later scored day against the same baseline window: served from the cache, still identical
    later = [slice_time(z, vertical.split_ns + 12 * NS_H, None) for z in vertical.faulty_eval]
    assert _same(detect_facility(later, None, vertical.baseline, cache=cache),
                 detect_facility(later, None, vertical.baseline, cache=None))
    assert cache.misses == n


def test_a_changed_baseline_window_or_value_is_not_served_from_the_cache(vertical):
    cache = BaselineCache()
    zone = next(z for z in vertical.faulty_eval if z.zone_id == "grow-a")
    b1 = vertical.baseline["grow-a"]
    d1 = detect_zone(zone, baseline=b1, cache=cache)
    # another window: the scored days themselves (faults included) as the baseline
    b2 = slice_time(zone, None, None)
    d2_fresh = detect_zone(zone, baseline=b2, cache=None)
    assert not _same(d1, d2_fresh), "the test needs baselines that give different detections"
    d2 = detect_zone(zone, baseline=b2, cache=cache)
    assert _same(d2, d2_fresh) and cache.misses == 2 and cache.hits == 0
    # the same window shortened by its first day: a new key
    b3 = slice_time(b1, int(b1.t_ns[0]) + 24 * NS_H, None)
    assert fingerprint(b3) != fingerprint(b1)
    assert _same(detect_zone(zone, baseline=b3, cache=cache), detect_zone(zone, baseline=b3, cache=None))
    assert cache.misses == 3
    # the same window with one stored value changed (a late rollup): a new key
    v = b1.values.copy()
    v[100, 0] += 1.0
    b4 = ZoneMinutes(b1.facility_id, b1.zone_id, b1.t_ns, v, b1.points, b1.context)
    assert fingerprint(b4) != fingerprint(b1)
    detect_zone(zone, baseline=b4, cache=cache)
    assert cache.misses == 4
    # and the original window is still the original entry
    assert _same(detect_zone(zone, baseline=b1, cache=cache), d1) and cache.hits == 1


def test_the_cache_is_bounded_least_recently_used(vertical):
    cache = BaselineCache(max_entries=2)
    zs = vertical.faulty_eval[:3]
    for z in zs:
        detect_zone(z, baseline=vertical.baseline[z.zone_id], cache=cache)
    assert len(cache) == 2
    detect_zone(zs[0], baseline=vertical.baseline[zs[0].zone_id], cache=cache)  # evicted: derived again
    assert cache.misses == 4 and cache.hits == 0
    # no baseline: the zone is its own reference and nothing is cached
    detect_zone(zs[1], cache=cache)
    assert cache.misses == 4 and len(cache) == 2
