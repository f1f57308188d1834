"""Live ingest of ``canopy/<facility>/<zone>/telemetry`` over Zenoh (and MQTT, :mod:`backend.ingest.mqtt_bridge`).

Modules, one per job (the key space they read is :mod:`twin.telemetry.keyspace`):

- :mod:`.ingest`: :class:`~.ingest.LiveIngest`, the service (configuration, life cycle, threads,
  counters), made of the four jobs below; :func:`~.ingest.port_open`.
- :mod:`.receiver`: the transports' queue, the flush worker and the one-transaction commit.
- :mod:`.segments`: open segments, their owner locks, rotation, archiving, crash recovery.
- :mod:`.fold`: committed samples into the rollups, then the alarm rules.
- :mod:`.backfill`: gaps queried from the edge's history and ingested as files.
- :mod:`.records` (the named records of the commit path), :mod:`.stats` (counters, latency
  histograms), :mod:`.catalogue` (zone and point look-ups).

The live benchmark is :func:`backend.ingest.bench.run_live_bench`.

Data path
---------
1. The Zenoh subscriber callback (and the MQTT bridge's ``on_message``) only appends
   ``(key, payload bytes, receive time, attachment)`` to a queue: no decoding, no I/O, nothing
   that can raise into the transport's thread.
2. A worker thread wakes every ``flush_interval_s``, drains the queue, groups the messages per
   zone by key, checks facility and zone against the catalogue (unknown: counted and logged as
   rejected with the reason), decodes each zone's messages at once
   (:func:`twin.telemetry.schema.decode_batch`; when the batch fails, message by message, so a
   malformed message is rejected alone with its reason and the others go on), drops duplicates (a sample time not after the
   zone's last one: the same sample over Zenoh and MQTT, or a replay), filters out the samples
   inside stored coverage (the file pipeline's overlap rule) and, in **one transaction per
   flush** with a fixed number of statements, COPYs each zone's samples into ``live_samples``
   (packed arrays: the committed *rollup input*) and extends the zone's live coverage rows. A
   sample counts as ingested when that transaction commits; this is what ``live_p99_s``
   measures.
3. A maintenance thread folds committed ``live_samples`` rows into the rollups every
   ``fold_interval_s`` (:meth:`.fold.Fold.fold`: rows claimed with ``FOR UPDATE SKIP LOCKED``,
   marked ``folded`` and rolled up in one transaction, so each sample is rolled up exactly once
   even with several ingest workers), evaluates alarm rules on the result, and archives
   segments: every ``segment_seconds`` (and at :meth:`LiveIngest.stop`) a facility's open
   segment is rotated, its rows are written into an MCAP file
   (:class:`twin.telemetry.writer.TelemetryWriter`), hashed, put into the archive, indexed
   (channels, quality events) and its ``archive_objects`` row set ``state = 'closed'``; folded
   rows of closed objects are deleted. The slow work never runs on the flush path.

Simulated runs
--------------
A put whose attachment declares a simulated timebase (:mod:`twin.telemetry.timebase`: an
accelerated edge, ``canopy edge run --speed 60``) belongs to that run, not to the facility's
real time line: its samples are checked against the declared clock (at most
``future_tolerance_s × speed`` ahead of ``sim_epoch + speed × (receive − wall_epoch)``) and
committed into ``sim_samples`` under the run's ``sim_runs`` row (migration ``0005_sim_runs``),
never into coverage, ``live_samples``, rollups, alarms or the archive; no backfill is asked for
them. An undeclared sample more than ``future_tolerance_s`` ahead of the server clock is refused
as ``clock_skew`` with a reason that says how to declare. :mod:`backend.ingest.sim_runs` reads
the runs back.

No double counting between live data and files
-----------------------------------------------
The rule is the file pipeline's: *a zone's time line belongs to whoever covered it first*, and
coverage is committed in the same transaction as the samples it stands for. A segment's archive
row is therefore created by the first flush that commits one of its samples, with
``state='open'``, ``original_name='live-open/<facility>/<token>.mcap'``, ``size_bytes=1`` and a
placeholder sha256 (the SHA-256 of the text ``canopy-live-open:<token>``, which no file content
will produce in practice). Each flush inserts or extends that object's ``zone_coverage`` rows;
rows span runs of consecutive sequence numbers of the samples committed (consecutive numbers
mean no sample is missing between them). A later upload of the same samples finds them covered
and skips them; a live sample inside an interval a file already covers is skipped likewise.
Both the live flush and the file pipeline take the transaction-scoped advisory lock
``canopy.zone:<facility>/<zone>`` before reading coverage. Raw reads of an open segment read
its ``live_samples`` rows (:func:`backend.ingest.query.read_raw`).

Crash recovery
--------------
The process that owns an open segment holds the session-level advisory lock
``canopy.live-open:<token>`` on a dedicated connection; PostgreSQL releases it when the process
dies. At start-up (and every ``recover_interval_s``) an ingest looks for open live objects whose
lock it can take: their owner is gone, and the object is archived from its ``live_samples``
rows exactly as a normal close would; the fold rolls up whatever the dead owner had not.

Gaps and backfill
-----------------
Per zone the worker keeps the last sequence number and sample time. A jump in sequence numbers
is a gap ``(t_last, t_next)``. At the first sample of a zone after start-up the worker asks for
every gap of the zone's stored coverage within ``backfill_horizon_s`` before that sample (holes
left by an earlier outage included, not only the time after the last coverage); a zone with no
coverage at all asks for everything the edge still buffers before that sample. Each gap is queried from the edge's history queryable
(``canopy/<f>/history?zone=..;start=..;end=..``, :func:`twin.telemetry.keyspace.history_selector`,
``ConsolidationMode.NONE``) by a backfill
thread; the replies are written into a small MCAP file and ingested with
:func:`backend.ingest.pipeline.ingest_file` (``source='live'``), so backfill obeys exactly the
same checks and overlap rule as an upload.

Latency
-------
For every sample committed live: ``latency`` = commit time − receive time, and ``age`` = commit
time − sample time ``t_ns`` (publish → commit when the edge stamps samples with the wall clock
of the same host, as the benchmark's publisher does). Both are kept in
:class:`.stats.LatencyHistogram` (log-spaced bins, 1 µs .. 1000 s).
"""
