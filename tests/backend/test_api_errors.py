"""The one map from domain errors to HTTP status codes (backend.api.errors) and the shared coverage rules."""

from __future__ import annotations

import numpy as np

from backend.alarms import AlreadyAcknowledged, BadRule, DuplicateRule
from backend.api.errors import http_status
from backend.archive.store import ArchiveError
from backend.errors import BackendError, DatabaseUnavailable, NotFound, UnknownFacility
from backend.ingest.coverage import covered, merge_intervals
from backend.ingest.errors import (CatalogueConflict, ClockSkew, CorruptFile, EmptyFile, TruncatedFile, UnknownZone,
                                   WrongSchema)
from backend.ingest.query import BadQuery


def test_each_domain_error_has_its_status() -> None:
    cases = {EmptyFile: 400, TruncatedFile: 400, CorruptFile: 400, WrongSchema: 422, UnknownFacility: 422,
             UnknownZone: 422, ClockSkew: 422, CatalogueConflict: 409, BadQuery: 422, BadRule: 422,
             DuplicateRule: 409, AlreadyAcknowledged: 409, NotFound: 404, ArchiveError: 503}
    assert {cls: http_status(cls("x")) for cls in cases} == cases
    assert http_status(DatabaseUnavailable("x")) == 500 and http_status(BackendError("x")) == 500


def test_merged_intervals_and_the_covered_mask() -> None:
    s, e = merge_intervals(np.array([50, 0, 10, 100], np.int64), np.array([60, 20, 30, 100], np.int64))
    assert (s.tolist(), e.tolist()) == ([0, 50, 100], [30, 60, 100])
    t = np.array([-1, 0, 30, 31, 55, 100, 101], np.int64)
    assert covered(t, s, e).tolist() == [False, True, True, False, True, True, False]
