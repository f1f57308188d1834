"""compose.yaml cannot run here (no Docker engine): check that it is consistent instead."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import typer.main
import yaml

from backend.cli import app

ROOT = Path(__file__).resolve().parents[1]
COMPOSE = yaml.safe_load((ROOT / "compose.yaml").read_text())
SERVICES = COMPOSE["services"]


def _cli_paths() -> set[tuple[str, ...]]:
    root = typer.main.get_command(app)
    out: set[tuple[str, ...]] = set()

    def walk(cmd, prefix):
        if not hasattr(cmd, "list_commands"):
            return
        ctx = cmd.context_class(cmd)
        for name in cmd.list_commands(ctx):
            out.add((*prefix, name))
            walk(cmd.get_command(ctx, name), (*prefix, name))

    walk(root, ())
    return out


def test_every_service_has_an_image_or_a_build():
    for name, svc in SERVICES.items():
        assert ("image" in svc) != ("build" in svc), f"service {name}: exactly one of image/build"
        if "image" in svc:
            assert re.fullmatch(r"[\w./-]+:[\w.-]+", svc["image"]), f"{name}: image must carry a pinned tag"
            assert not svc["image"].endswith(":latest"), f"{name}: no floating tags"


def test_dependencies_exist_and_conditions_are_valid():
    for name, svc in SERVICES.items():
        deps = svc.get("depends_on", {})
        for dep, spec in (deps.items() if isinstance(deps, dict) else ((d, {}) for d in deps)):
            assert dep in SERVICES, f"{name} depends on unknown service {dep}"
            cond = spec.get("condition", "service_started")
            assert cond in {"service_started", "service_healthy", "service_completed_successfully"}
            if cond == "service_healthy":
                assert "healthcheck" in SERVICES[dep], f"{name} waits for {dep} to be healthy but it has no healthcheck"


def test_host_ports_are_unique():
    seen: dict[str, str] = {}
    for name, svc in SERVICES.items():
        for p in svc.get("ports", []):
            host = str(p).split(":")[0]
            assert host not in seen, f"host port {host} used by {seen.get(host)} and {name}"
            seen[host] = name


def test_named_volumes_are_declared():
    declared = set(COMPOSE.get("volumes", {}))
    for name, svc in SERVICES.items():
        for v in svc.get("volumes", []):
            src = v.split(":")[0]
            if not src.startswith((".", "/")):
                assert src in declared, f"{name} uses undeclared volume {src}"


def test_canopy_commands_exist():
    paths = _cli_paths()
    for name, svc in SERVICES.items():
        cmd = svc.get("command")
        if cmd and cmd[0] == "canopy":
            words = tuple(w for w in cmd[1:] if not w.startswith("-"))
            assert any(words[: len(p)] == p for p in paths if len(p) >= 1), f"{name}: `canopy {' '.join(cmd[1:])}` is not a command"


def test_database_url_matches_db_service():
    env = SERVICES["api"]["environment"]
    db = SERVICES["db"]["environment"]
    m = re.fullmatch(r"postgresql://(\w+):(\w[\w-]*)@db:5432/(\w+)", env["DATABASE_URL"])
    assert m, env["DATABASE_URL"]
    assert m.groups() == (db["POSTGRES_USER"], db["POSTGRES_PASSWORD"], db["POSTGRES_DB"])


def test_zenoh_endpoint_matches_router_port():
    connect = SERVICES["api"]["environment"]["CANOPY_ZENOH_CONNECT"]
    assert "tcp/zenoh:7447" in connect
    assert any(str(p).endswith(":7447") for p in SERVICES["zenoh"]["ports"])


def test_archive_is_the_objectstore_bucket():
    from backend.archive import parse_archive_url

    env = SERVICES["api"]["environment"]
    minio = SERVICES["objectstore"]["environment"]
    bucket, _ = parse_archive_url(env["CANOPY_ARCHIVE_URL"])
    assert env["CANOPY_S3_ENDPOINT_URL"] == "http://objectstore:9000"
    assert any(str(p).endswith(":9000") for p in SERVICES["objectstore"]["ports"])
    assert (env["AWS_ACCESS_KEY_ID"], env["AWS_SECRET_ACCESS_KEY"]) == (minio["MINIO_ROOT_USER"],
                                                                          minio["MINIO_ROOT_PASSWORD"])
    init = SERVICES["archive-init"]
    assert init["environment"] == env and "--create-bucket" in init["command"]
    assert SERVICES["api"]["depends_on"]["archive-init"] == {"condition": "service_completed_successfully"}


@pytest.mark.parametrize("path", ["pyproject.toml", "requirements.lock", "migrations", "datasets"])
def test_dockerfile_copies_what_exists(path):
    text = (ROOT / "Dockerfile").read_text()
    assert path in text and (ROOT / path).exists()


def test_live_workers_split_the_demo_fleet_into_disjoint_shares():
    import tomllib

    fleet = {f["id"] for f in tomllib.loads((ROOT / "datasets/fleets/demo-fleet.toml").read_text())["facilities"]}
    shares = []
    for name, svc in COMPOSE["services"].items():
        cmd = svc.get("command") or []
        if cmd[:3] == ["canopy", "ingest-live", "run"]:
            assert cmd[cmd.index("--connect") + 1] == "tcp/zenoh:7447", name
            shares.append({cmd[i + 1] for i, w in enumerate(cmd) if w == "--facility"})
    assert len(shares) >= 2
    assert all(s for s in shares) and sum(len(s) for s in shares) == len(set().union(*shares))  # disjoint
    assert set().union(*shares) == fleet  # every demo facility has a worker
