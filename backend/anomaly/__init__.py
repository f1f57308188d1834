"""L1 anomaly detection in the backend: the detectors' input from the 1-minute rollups
(:mod:`.data`), their detections stored as alarms with repeat suppression (:mod:`.store`),
published on Zenoh (:mod:`.publish`), and the one call that does all three (:mod:`.service`).
The detectors themselves are :mod:`fleet.anomaly`. See ``docs/ingest.md``, "Anomaly alarms"."""
