"""``canopy demo``: everything that exists, end to end, on the embedded default.

Each step prints what it did; a failing step stops the demo with its error (exit code 2 from the
CLI). Later capabilities add their steps here.
"""

from __future__ import annotations

import threading
import time
from datetime import timedelta
from pathlib import Path

import httpx
from rich.console import Console

from .config import Settings, load_settings


def _step(console: Console, title: str) -> None:
    console.rule(f"[bold]{title}")


def _start_api(app, port: int) -> tuple:
    """Run ``app`` with uvicorn on ``127.0.0.1:port`` in a daemon thread; ``(server, thread, base
    URL)`` once it serves (RuntimeError, the server stopped, if it does not within 20 s)."""
    import uvicorn

    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 20
    while not server.started:
        if time.monotonic() > deadline or not thread.is_alive():
            server.should_exit = True
            thread.join(timeout=10)
            raise RuntimeError("the API server did not start within 20 s")
        time.sleep(0.05)
    return server, thread, f"http://127.0.0.1:{port}"


def _serve_once(app, console: Console, summary: dict | None = None) -> dict:
    """Run the API on a loopback port in a thread, query /healthz, stop it."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server, thread, base = _start_api(app, port)
    try:
        health = httpx.get(f"{base}/healthz", timeout=10).json()
        for upload in (summary or {}).get("upload", []):
            for attempt in ("upload", "upload again"):
                with open(upload, "rb") as fh:  # streamed, not read into memory
                    r = httpx.post(f"{base}/api/v1/ingest/mcap", params={"name": Path(upload).name}, content=fh,
                                   headers={"content-type": "application/octet-stream"}, timeout=120)
                body = r.json()
                if r.status_code not in (200, 201):
                    raise RuntimeError(f"POST /api/v1/ingest/mcap {Path(upload).name}: {r.status_code} {body}")
                console.print(f"POST {base}/api/v1/ingest/mcap ({Path(upload).name}, {attempt}) -> {r.status_code} "
                              f"{body['message']}")
                summary.setdefault("upload_status", []).append(body["status"])
        facilities = httpx.get(f"{base}/api/v1/facilities", timeout=10).json()
        docs = httpx.get(f"{base}/openapi.json", timeout=10).json()
        console.print(f"GET {base}/healthz -> {health['status']} (PostgreSQL {health['database'].get('server_version')}, "
                      f"schema {health['database'].get('revision')})")
        console.print(f"GET {base}/api/v1/facilities -> {len(facilities)} facilities")
        console.print(f"OpenAPI: {len(docs['paths'])} paths documented at {base}/docs")
        if summary and "query_point" in summary:
            start, end = summary["query_window"]
            r = httpx.get(f"{base}/api/v1/telemetry", timeout=30, params={
                "point": summary["query_point"], "start": start, "end": end, "resolution": "15m"})
            r.raise_for_status()
            body = r.json()
            n = body["n"]
            mean = [round(v, 2) for v in body["columns"].get("mean", []) if v is not None][:4]
            console.print(f"GET {base}/api/v1/telemetry?point={summary['query_point']}&resolution=15m -> {n} buckets "
                          f"({body['point']['unit']}; first means {mean})")
            summary["query_buckets"] = n
        return health
    finally:
        server.should_exit = True
        thread.join(timeout=10)


def shipped_facilities() -> list[Path]:
    """The example facility specs in ``datasets/facilities`` (libraries of templates/recipes excluded)."""
    from twin.spec.load import DATA_DIR

    return sorted(p for p in DATA_DIR.glob("*.toml") if p.stem not in {"equipment-templates", "recipes"})


DEMO_FLEET = Path(__file__).resolve().parents[1] / "datasets" / "fleets" / "demo-fleet.toml"


def _live(engine, store, fleet, settings: Settings, console: Console, *, seconds: float) -> dict:
    """Edge agent of the fleet's first facility publishing over Zenoh to a live ingest on loopback;
    a second facility's zone published over MQTT when a broker listens on 127.0.0.1:1883."""
    import socket

    import sqlalchemy as sa

    from twin.edge.cli import build_agent
    from twin.telemetry.keyspace import telemetry_key, zenoh_config
    from twin.telemetry.schema import encode_zone_sample

    from .ingest.live.ingest import LiveIngest, port_open
    from .ingest.mqtt_bridge import MqttBridge

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    ing = LiveIngest(engine, store, session_config=zenoh_config(listen=[f"tcp/127.0.0.1:{port}"]),
                     flush_interval_s=0.5, fold_interval_s=2.0, spool_dir=settings.home_dir / "live-spool")
    ing.start()
    live_t0 = time.time_ns() // 60_000_000_000 * 60  # minute of the start [s since the epoch]
    first = fleet.entries[0]
    agent = build_agent(first.facility, buffer_dir=settings.home_dir / "edge" / first.id, source="diurnal",
                        connect=[f"tcp/127.0.0.1:{port}"])
    mqtt_note = "no MQTT broker on 127.0.0.1:1883: MQTT step skipped"
    bridge = client = None
    if len(fleet.entries) > 1 and port_open("127.0.0.1", 1883):
        import paho.mqtt.client as mqtt

        bridge = MqttBridge("127.0.0.1", 1883, sink=ing)
        bridge.start()
        client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"canopy-demo-{port}")
        client.connect("127.0.0.1", 1883)
        client.loop_start()
    try:
        runner = threading.Thread(target=agent.run, kwargs={"duration_s": seconds}, daemon=True)
        runner.start()
        if client is not None:
            other = fleet.entries[1]
            zone = other.facility.zones[0]
            n = len(zone.sensor_points())
            t0 = time.time_ns() // 10**9 * 10**9
            for k in range(int(seconds)):
                payload = encode_zone_sample(facility_id=other.id, zone_id=zone.id, t_ns=t0 + k * 10**9, sequence=k,
                                             values=[20.0 + 0.01 * j for j in range(n)])
                client.publish(telemetry_key(other.id, zone.id), payload, qos=1).wait_for_publish(5)
                time.sleep(1.0)
            mqtt_note = f"MQTT: {int(seconds)} samples of {other.id}/{zone.id} published to 127.0.0.1:1883"
        runner.join(seconds + 60)
        ing.wait_idle(timeout_s=60)
    finally:
        if client is not None:
            client.loop_stop()
            client.disconnect()
        if bridge is not None:
            bridge.stop()
        ing.stop()
        agent.close()
    s = ing.summary()
    with engine.connect() as conn:
        rolled = int(conn.execute(sa.text(
            "SELECT coalesce(sum(r.n), 0) FROM rollup_1m r JOIN points p ON p.id = r.point_id "
            "JOIN zones z ON z.id = p.zone_id WHERE z.facility_id = :f AND p.index = 0 "
            "AND r.bucket >= to_timestamp(:t0)"), {"f": first.id, "t0": live_t0}).scalar())
    p99 = s["age_p99_s"]
    console.print(f"Zenoh: {s['by_transport'].get('zenoh', 0)} zone samples received, {s['committed']} committed "
                  f"(p99 sample time -> commit {p99 if p99 is None else round(p99, 3)} s), {rolled} zone samples of "
                  f"{first.id} in the rollups, {s['segments_closed']} MCAP segment(s) archived")
    console.print(mqtt_note + (f" -> {s['by_transport'].get('mqtt', 0)} received" if client is not None else ""))
    return {"received": s["received"], "committed": s["committed"], "rolled_up": rolled,
            "by_transport": s["by_transport"], "segments_closed": s["segments_closed"], "age_p99_s": p99}


def _learning(engine, store, settings: Settings, console: Console, *, days: float) -> dict:
    """The demo fleet at 60 s polling for ``days`` days, ingested; the fleet autoencoder trained on
    the stored rollups of all but the last day (normal operation by assumption: the faults of the
    schedule are in it too) and registered; the L1 detectors on the last day of each facility
    against the days before as baseline; alarms by category; the site ranking of the last day."""
    from twin.fleetgen.generate import generate_fleet
    from twin.spec.fleet import load_fleet

    from .anomaly.service import detect_and_store
    from .anomaly.store import anomaly_summary
    from .ingest.pipeline import ingest_file
    from rich.markup import escape

    from . import sites
    from .model_training import TrainRequest, train_and_register

    fleet = load_fleet(DEMO_FLEET)
    out_dir = settings.home_dir / "fleet" / f"{fleet.name}-60s"
    t0 = time.perf_counter()
    generate_fleet(DEMO_FLEET, days=days, out_dir=out_dir, workers=2, show_progress=False, sample_period_s=60)
    files = sorted(out_dir.glob("*.mcap"))
    results = [ingest_file(f, engine=engine, store=store, source="cli") for f in files]
    console.print(f"{len(files)} files at 60 s polling ({days:g} days each), ingested in "
                  f"{time.perf_counter() - t0:.1f} s: " + ", ".join(f"{f.stem} {r.status}" for f, r in zip(files, results)))
    start = min(e.start_utc for e in fleet.entries)
    train_end = start + timedelta(days=days - 1)
    train_end_ns = int(train_end.timestamp()) * 10**9
    row = train_and_register(engine, store, TrainRequest(kind="anomaly_autoencoder", days=days - 1, epochs=6, seed=0,
                                                         end_ns=train_end_ns))
    m = row["metrics"]
    console.print(f"fleet autoencoder v{row['version']}: {m['zones']} zones x {days - 1:g} days of stored 1-minute "
                  f"rollups, trained in {m['train_wall_s']:.1f} s, threshold {m['threshold']:.4g} (calibrated to "
                  f"{m['false_alarm_target_per_zone_month']:g} alarms per zone-month on the held-out end)")
    detected = {}
    for e in fleet.entries:
        d0 = max(train_end, e.start_utc + timedelta(days=1))
        d1 = e.start_utc + timedelta(days=days)
        res = detect_and_store(engine, e.id, int(d0.timestamp()) * 10**9, int(d1.timestamp()) * 10**9, model="latest")
        detected[e.id] = res["detections"]
    with engine.connect() as conn:
        summ = anomaly_summary(conn)
    by_cat = {c: v["total"] for c, v in summ["categories"].items()}
    console.print(f"L1 anomaly alarms by category: " + ", ".join(f"{c} {n}" for c, n in by_cat.items())
                  + f" ({summ['total']} in all; detections per facility {detected})")
    day_end = start + timedelta(days=days)
    with engine.connect() as conn:
        doc = sites.clean(sites.ranking(conn, store, start=day_end - timedelta(days=1), end=day_end))
    for line in sites.ranking_lines(doc, reasons=1):
        console.print(escape(line), highlight=False)
    return {"files": len(files), "model_version": row["version"], "alarms_by_category": by_cat,
            "alarms": summ["total"], "ranking": [r["facility_id"] for r in doc["ranking"]]}


RECIPE_FACILITY = "demo-oh-vertical"
"""The demo facility whose recipe change goes through the L4 workflow (step 9)."""


def _recipe_change(engine, store, settings: Settings, console: Console, *, days: float) -> dict:
    """Step 9: the L4 workflow on a demo facility with every real part: demo users, the recipe
    library, three growth cycles entered as demo records, a calibration of the facility's twin on its
    stored telemetry (step 8's days), an agronomist's proposal, its what-if on the calibrated twin,
    approval by a second user, deployment to a live edge agent over Zenoh on loopback and its ack,
    the audit chain verified and anchored."""
    import copy
    import socket

    import zenoh
    from rich.markup import escape
    from sqlalchemy.orm import Session

    from twin.edge.cli import build_agent
    from twin.spec.fleet import load_fleet
    from twin.telemetry.keyspace import zenoh_config

    from . import audit, auth, recipes, workflow
    from .calibration import calibrate_facility
    from .principal import AccessRefused

    fleet = load_fleet(DEMO_FLEET)
    entry = next(e for e in fleet.entries if e.id == RECIPE_FACILITY)
    fac = entry.facility
    recipe_id = next(z.recipe for z in fac.zones if z.recipe)
    with Session(engine) as s, s.begin():
        creds = auth.ensure_demo_users(s)
        who = {role: auth.principal_for(s, name) for name, _, role in creds}
    ana, bob = who["agronomist"], who["approver"]
    for name, password, role in creds:
        console.print(f"demo user {name} ({role}, every facility): password {password}", highlight=False)
    t_start = int(entry.start_utc.timestamp()) * 10**9
    day = 86_400 * 10**9
    with Session(engine, expire_on_commit=False) as s, s.begin():
        recipes.import_library(s, ana)
        recipes.assign(s, bob, RECIPE_FACILITY, recipe_id, reason="demo: the recipe the facility's spec runs")
        for i in range(3):  # demo records, not measurements: L4 needs three documented cycles
            c = recipes.start_cycle(s, ana, RECIPE_FACILITY, started_ns=t_start - (3 - i) * 40 * day)
            recipes.complete_cycle(s, ana, c.id, yield_g_m2=2900.0 + 40 * i, quality="A",
                                   notes="demo record entered by canopy demo (not a measurement)",
                                   ended_ns=t_start - (3 - i) * 40 * day + 35 * day)
        base = recipes.current_recipe(s, RECIPE_FACILITY)
        base_body, base_version = copy.deepcopy(base.body), base.version
    console.print(f"{RECIPE_FACILITY} runs {recipe_id} v{base_version}; 3 completed cycles recorded (demo records)")

    t0 = time.perf_counter()
    cal = calibrate_facility(engine, RECIPE_FACILITY, train_from_ns=t_start + 2 * day, train_to_ns=t_start + 3 * day,
                             heldout_days=min(0.5, days - 3), store=store, max_nfev=3, spinup_h=3)
    held = cal.errors.get("heldout", {})
    console.print(escape(f"calibration v{cal.version} of {RECIPE_FACILITY}'s twin on 1 stored day in "
                  f"{time.perf_counter() - t0:.0f} s: held-out air T RMSE {held.get('air_t_c', {}).get('rmse', float('nan')):.2f} °C, "
                  f"RH {held.get('rh_pct', {}).get('rmse', float('nan')):.2f} %RH, CO2 "
                  f"{held.get('co2_ppm', {}).get('rmse', float('nan')):.0f} ppm; not identified: "
                  f"{', '.join(u['param'] for u in cal.unidentified) or 'none'}"), highlight=False)

    proposed = copy.deepcopy(base_body)
    stage = proposed["stages"][-1]
    stage["vpd_day_kpa"] = round(stage["vpd_day_kpa"] + 0.1, 3)
    with Session(engine, expire_on_commit=False) as s, s.begin():
        p = workflow.propose(s, ana, RECIPE_FACILITY, proposed, note="demo: a drier day in the last stage")
    console.print(f"proposal {p.id} by {ana.name}: " + "; ".join(recipes.format_diff(p.diff)), highlight=False)
    t0 = time.perf_counter()
    p = workflow.simulate(engine, ana, p.id, days=1.0, seed=0, start_ns=t_start)
    if p.state != "simulated":
        raise RuntimeError(f"proposal {p.id}: the what-if did not complete: {p.error}")
    with Session(engine) as s:
        run = workflow.latest_whatif(s, p.id)
        m, conf = run.result["metrics"], run.result.get("confidence")
    def _d(name: str) -> str:
        d = m[name]["diff"]
        return f"{name} {d['value']:+.3g}"
    console.print(f"what-if run {run.id} (1 day, current vs proposed, calibration v{cal.version}) in "
                  f"{time.perf_counter() - t0:.0f} s: " + ", ".join(_d(k) for k in ("vpd_mean_kpa", "rh_mean_pct", "total_kwh",
                                                                                   "energy_cost", "yield_proxy_kg") if k in m)
                  + (f"; confidence {conf['score']:.2f}" if isinstance(conf, dict) and "score" in conf else ""),
                  highlight=False)
    try:
        with Session(engine) as s, s.begin():
            workflow.approve(s, ana, p.id, "approving my own proposal")
    except (workflow.ApprovalRefused, AccessRefused) as exc:
        console.print(f"{ana.name} approving: refused ({escape(str(exc))})", highlight=False)
    with Session(engine, expire_on_commit=False) as s, s.begin():
        p = workflow.approve(s, bob, p.id, "demo: drier days at no extra energy in the twin")
    console.print(f"proposal {p.id} approved by {bob.name}")

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    agent = build_agent(fac, buffer_dir=settings.home_dir / "edge-recipe-demo", listen=[f"tcp/127.0.0.1:{port}"],
                        source="diurnal", fleet=fleet.name)
    agent.start()
    cloud = zenoh.open(zenoh_config(connect=[f"tcp/127.0.0.1:{port}"]))
    try:
        end = time.monotonic() + 10
        while time.monotonic() < end and not cloud.info.peers_zid():
            time.sleep(0.02)
        p = workflow.deploy(engine, bob, p.id, zenoh_session=cloud, timeout_s=10)
    finally:
        cloud.close()
        agent.close()
    console.print(f"deployed to {RECIPE_FACILITY}'s edge agent over Zenoh: ack {p.ack}", highlight=False)
    with Session(engine, expire_on_commit=False) as s, s.begin():
        rep = audit.verify(s, store=store)
        a = audit.anchor(s, store)
    console.print(f"audit chain {'intact' if rep.ok else 'TAMPERED'}: {rep.entries} entries"
                  + (f", head {a.seq} anchored as {a.archive_key}" if a is not None else ""))
    return {"users": [c[0] for c in creds], "passwords": {c[0]: c[1] for c in creds}, "proposal": p.id,
            "state": p.state, "ack": p.ack, "calibration": cal.version, "whatif": run.id, "audit_ok": rep.ok,
            "audit_entries": rep.entries}


def _serve(engine, store, settings: Settings, console: Console, *, summary: dict, serve: bool,
           port: int = 8000, view_port: int = 8080) -> dict:
    """Step 10: the web pages (the API server, in this process), the 3D view of a demo facility's
    stored day read back over the API and its Rerun recording (``canopy view ... --rerun``, its own
    process: the viewer reads the backend over HTTP only); their URLs, then served until Ctrl-C
    (``serve``) or stopped at once."""
    import socket
    import subprocess
    import sys

    from twin.spec.fleet import load_fleet

    from .api.app import create_app

    def _free(want: int) -> int:
        with socket.socket() as sk:
            try:
                sk.bind(("127.0.0.1", want))
            except OSError:
                sk.bind(("127.0.0.1", 0))
            return sk.getsockname()[1]

    port, view_port = _free(port), _free(view_port)
    app = create_app(engine)
    app.state.archive = store
    server, thread, base = _start_api(app, port)
    view = None
    try:
        fleet = load_fleet(DEMO_FLEET)
        entry = next(e for e in fleet.entries if e.id == RECIPE_FACILITY)
        t1 = entry.start_utc + timedelta(days=4)
        rrd = settings.home_dir / f"{entry.id}.rrd"
        cmd = [sys.executable, "-m", "backend.cli", "view", "--facility", entry.id, "--api", base,
               "--from", (t1 - timedelta(days=1)).isoformat(), "--to", t1.isoformat(), "--port", str(view_port),
               "--rerun", str(rrd)] + ([] if serve else ["--no-block"])
        view = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        lines: list[str] = []
        view_url = None
        deadline = time.monotonic() + 120
        for line in view.stdout:  # type: ignore[union-attr]
            lines.append(line.rstrip())
            if line.startswith("open "):
                view_url = line.split()[1]
                break
            if time.monotonic() > deadline:
                break
        if view_url is None:
            view.wait(timeout=30)
            raise RuntimeError("the 3D view did not start: " + " / ".join(lines[-5:]))
        wrote = next((ln for ln in lines if ln.startswith("wrote ")), "")
        urls = {"fleet": f"{base}/ui/fleet", "login": f"{base}/login", "alarms": f"{base}/ui/alarms",
                "recipes": f"{base}/ui/recipes", "approvals": f"{base}/ui/approvals", "api_docs": f"{base}/docs",
                "view3d": view_url}
        for k, u in urls.items():
            console.print(f"{k:>10}: {u}", highlight=False)
        detail = wrote[wrote.find("(") + 1:wrote.rfind(")")] if "(" in wrote else "not written"
        console.print(f"{'rerun':>10}: {rrd} ({detail}; open it with: rerun {rrd})", highlight=False)
        for name, pw in summary.get("recipes", {}).get("passwords", {}).items():
            console.print(f"log in as {name} / {pw}", highlight=False)
        out = {"urls": urls, "rrd": str(rrd)}
        if serve:
            import signal

            def _stop(signum, frame):  # SIGTERM stops the demo's servers as Ctrl-C does
                raise KeyboardInterrupt

            previous = signal.signal(signal.SIGTERM, _stop)
            console.print("serving until Ctrl-C ...")
            try:
                while thread.is_alive() and view.poll() is None:
                    time.sleep(0.5)
            except KeyboardInterrupt:
                console.print("stopped")
            finally:
                signal.signal(signal.SIGTERM, previous)
        return out
    finally:
        if view is not None:
            if view.poll() is None:
                view.send_signal(2)  # SIGINT: the view stops as on Ctrl-C
            try:
                view.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                view.kill()
                view.communicate()
        server.should_exit = True
        thread.join(timeout=10)


def run_demo(*, home: str | None = None, console: Console | None = None, fleet_hours: float = 2.0,
             live_seconds: float = 10.0, learn_days: float = 4.0, serve: bool = False) -> dict:
    """Run the demo; return a summary dict (used by the tests)."""
    console = console or Console()
    settings = load_settings(home=Path(home)) if home else load_settings()
    summary: dict = {}

    from .db import migrate
    from .db.engine import database_url, make_engine

    _step(console, "1. database")
    url = database_url(settings)
    engine = make_engine(url)
    before, after = migrate.upgrade(engine)
    where = "embedded PostgreSQL under " + str(settings.pg_dir) if not settings.database_url else "DATABASE_URL"
    console.print(f"{where}: schema {before or '(empty)'} -> {after}")
    summary["revision"] = after

    _step(console, "2. facility catalogue")
    from sqlalchemy.orm import Session

    from .catalog import register_file

    registered = []
    with Session(engine) as session:
        for path in shipped_facilities():
            reg = register_file(session, path, replace=True)
            registered.append(reg)
            console.print(f"{path.name}: {reg.facility_id} ({reg.zones} zones, {reg.points} points)")
        session.commit()
    summary["facilities"] = {r.facility_id: {"zones": r.zones, "points": r.points} for r in registered}

    _step(console, "3. psychrometrics (paper eqs. 1, 2, 5)")
    from twin import psychro

    vpd = float(psychro.vpd_air_kpa(24.0, 55.0))
    rh = float(psychro.rh_for_vpd(25.5, vpd))
    console.print(f"24.0 °C / 55 % RH -> VPD {vpd:.3f} kPa; the same VPD at 25.5 °C needs {rh:.1f} % RH "
                  "(the paper's text says 52 %; its equations give this value)")
    summary["paper_point"] = {"vpd_kpa": vpd, "rh_at_25_5_pct": rh}

    _step(console, f"4. simulated demo fleet ({fleet_hours:g} h at 1 s, twin + controllers + sensors + faults)")
    from twin.spec.fleet import load_fleet
    from twin.fleetgen.generate import generate_fleet

    fleet_file = DEMO_FLEET
    fleet = load_fleet(fleet_file)
    out_dir = settings.home_dir / "fleet" / fleet.name
    generated = generate_fleet(fleet_file, days=fleet_hours / 24.0, out_dir=out_dir, workers=2, show_progress=False)
    files = sorted(out_dir.glob("*.mcap"))
    console.print(f"{len(files)} MCAP files in {out_dir} ({sum(f.stat().st_size for f in files) / 1e6:.1f} MB)")
    summary["fleet_files"] = [str(f) for f in files]

    _step(console, "5. ingest (archive + index + rollups in PostgreSQL)")
    import hashlib

    from .catalog import register_facility
    from .ingest.pipeline import ingest_file
    from backend.archive.store import open_store

    with Session(engine) as session:
        for entry in fleet.entries:
            register_facility(session, entry.facility, spec_sha256=hashlib.sha256(entry.spec_toml).hexdigest(),
                              replace=True)
        session.commit()
    store = open_store(settings)
    cli_files, summary["upload"] = files[:-1], [str(f) for f in files[-1:]]  # the last one goes over HTTP in step 6
    results = [ingest_file(f, engine=engine, store=store, source="cli") for f in cli_files]
    for f, r in zip(cli_files, results):
        console.print(f"{f.name}: {r.summary()}")
    again = ingest_file(files[0], engine=engine, store=store, source="cli")
    console.print(f"{files[0].name} again: {again.summary()}")
    summary["ingest"] = [{"status": r.status, "values": r.values_rolled_up} for r in results]
    summary["ingest_again"] = again.status
    first = fleet.entries[0]
    zone = first.facility.zones[0]
    summary["query_point"] = f"{first.id}/{zone.id}/{zone.sensor_points()[0].point}"
    summary["query_window"] = (first.start_utc.isoformat(), (first.start_utc + timedelta(hours=fleet_hours)).isoformat())

    _step(console, "6. API")
    from .api.app import create_app

    app = create_app(engine)
    app.state.archive = store
    summary["health"] = _serve_once(app, console, summary)

    _step(console, f"7. live ingest ({live_seconds:g} s: edge agent -> Zenoh on loopback -> PostgreSQL; MQTT bridge)")
    summary["live"] = _live(engine, store, fleet, settings, console, seconds=live_seconds)

    _step(console, f"8. fleet learning ({learn_days:g} days of the demo fleet at 60 s polling: fleet autoencoder, "
                   "L1 anomaly alarms by category, site ranking)")
    summary["learning"] = _learning(engine, store, settings, console, days=learn_days)

    _step(console, "9. a recipe change through L4 (calibrated twin, what-if, second-user approval, "
                   "deployment to a live edge, audit)")
    summary["recipes"] = _recipe_change(engine, store, settings, console, days=learn_days)

    _step(console, "10. web pages, 3D view and Rerun recording" + (" (served until Ctrl-C)" if serve else ""))
    summary["serve"] = _serve(engine, store, settings, console, summary=summary, serve=serve)

    engine.dispose()
    console.rule("[green]demo finished")
    return summary
