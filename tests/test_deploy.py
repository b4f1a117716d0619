"""Every file under deploy/ is loaded and checked here: systemd units (keys,
the notify/watchdog contract, and `systemd-analyze verify` where it is
installed), vehicle configs through the program's own loader and their
driver tables through the driver's settings class, Zenoh configs through
the transport's loader, the mavlink-router config as INI, and the CAN
bring-up script with `bash -n` and a run against a recording `ip`."""

from __future__ import annotations

import configparser
import ipaddress
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from drivers.mavlink.config import MavlinkSettings
from drivers.odrive_can.config import OdriveCanConfig
from fleetctl.settings import from_table
from fleetctl.transport.zenoh_bus import ZenohConfigError, config_from_file
from fleetctl.vehicle_config import load_vehicle_config
from sim_backend.sim_driver import SimDriverConfig

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ROOT / "deploy"
DRIVER_SETTINGS = {"mavlink": MavlinkSettings, "odrive-can": OdriveCanConfig, "sim": SimDriverConfig}

# which test validates which files: a file under deploy/ that no rule covers fails test_every_deploy_file_is_validated
RULES = {
    "systemd unit": lambda p: p.parent.name == "systemd" and p.suffix == ".service",
    "systemd drop-in": lambda p: p.parent.name.endswith(".service.d") and p.suffix == ".conf",
    "vehicle config": lambda p: p.parent.name == "vehicles" and p.suffix == ".toml",
    "zenoh config": lambda p: p.parent.name == "zenoh" and p.suffix == ".json5",
    "mavlink-router config": lambda p: p.parent.name == "mavlink-router" and p.suffix == ".conf",
    "shell script": lambda p: p.suffix == ".sh",
}


def _files(rule: str) -> list[Path]:
    return sorted(p for p in DEPLOY.rglob("*") if p.is_file() and RULES[rule](p))


def test_every_deploy_file_is_validated():
    uncovered = [str(p.relative_to(ROOT)) for p in DEPLOY.rglob("*") if p.is_file() and not any(r(p) for r in RULES.values())]
    assert not uncovered, f"no test validates {uncovered}: add a rule to tests/test_deploy.py"
    for rule in RULES:
        assert _files(rule), f"no {rule} under deploy/"


# ------------------------------------------------------------------ systemd
# the directives these units may use, per section: a misspelt key (WatchDogSec) is silently ignored by systemd
KNOWN = {
    "Unit": {"Description", "Documentation", "Wants", "Requires", "BindsTo", "After", "Before", "StartLimitIntervalSec", "StartLimitBurst"},
    "Service": {"Type", "NotifyAccess", "ExecStart", "ExecStop", "WatchdogSec", "WatchdogSignal", "TimeoutStartSec", "TimeoutStopSec",
                "Restart", "RestartSec", "RemainAfterExit", "User", "Group", "SupplementaryGroups", "Environment",
                "NoNewPrivileges", "ProtectSystem", "ProtectHome", "PrivateTmp"},
    "Install": {"WantedBy"},
}


def parse_unit(path: Path) -> dict[str, dict[str, list[str]]]:
    """systemd's INI dialect: repeated keys allowed, comments on their own line, sections as in KNOWN."""
    sections: dict[str, dict[str, list[str]]] = {}
    current = None
    for n, raw in enumerate(path.read_text().splitlines(), start=1):
        line = raw.strip()
        if not line or line[0] in "#;":
            continue
        if line.startswith("["):
            assert line.endswith("]"), f"{path}:{n}: bad section line"
            current = sections.setdefault(line[1:-1], {})
            assert line[1:-1] in KNOWN, f"{path}:{n}: unknown section {line}"
            continue
        assert current is not None and "=" in line, f"{path}:{n}: not KEY=VALUE inside a section"
        key, value = (s.strip() for s in line.split("=", 1))
        section = [s for s, keys in sections.items() if keys is current][0]
        assert key in KNOWN[section], f"{path}:{n}: {key} is not a directive of [{section}] these units use"
        current.setdefault(key, []).append(value)
    return sections


def _one(unit, section, key) -> str:
    (value,) = unit[section][key]
    return value


UNITS = {p.name: p for p in _files("systemd unit")}


def test_vehicle_unit_is_notify_with_a_watchdog_and_restarts():
    unit = parse_unit(UNITS["fleetctl-vehicle@.service"])
    assert _one(unit, "Service", "Type") == "notify" and _one(unit, "Service", "NotifyAccess") == "main"
    watchdog_s = float(_one(unit, "Service", "WatchdogSec"))
    # fleetctl/sdnotify.py pings 4x per WatchdogSec, but never faster than a tick: at the slowest rate (1 Hz) a
    # tick is 1 s, so WatchdogSec must leave room for one late tick
    assert watchdog_s >= 2.0
    assert _one(unit, "Service", "WatchdogSignal") == "SIGTERM"  # the program's handler stops the vehicle
    assert _one(unit, "Service", "Restart") == "always" and float(_one(unit, "Service", "RestartSec")) > 0
    assert _one(unit, "Unit", "StartLimitIntervalSec") == "0"
    exec_start = _one(unit, "Service", "ExecStart").split()
    assert exec_start[0].startswith("/") and exec_start[1:3] == ["vehicle", "--config"]
    assert exec_start[3] == "/etc/fleetctl/vehicles/%i.toml"  # deploy/vehicles/ copied to /etc/fleetctl/
    assert "time-sync.target" in " ".join(unit["Unit"]["After"])
    assert "dialout" in _one(unit, "Service", "SupplementaryGroups")
    assert unit["Install"]["WantedBy"] == ["multi-user.target"]


def test_router_unit_runs_the_shipped_router_config():
    unit = parse_unit(UNITS["fleetctl-router.service"])
    exec_start = _one(unit, "Service", "ExecStart").split()
    assert exec_start[1:3] == ["router", "--zenoh-config"]
    assert (DEPLOY / "zenoh" / Path(exec_start[3]).name).is_file()
    assert _one(unit, "Service", "Restart") == "always"


def test_can_unit_and_the_odrive_drop_in_agree_with_the_vehicle_config():
    can = parse_unit(UNITS["fleetctl-can@.service"])
    assert _one(can, "Service", "Type") == "oneshot" and _one(can, "Service", "RemainAfterExit") == "yes"
    assert Path(_one(can, "Service", "ExecStart").split()[0]).name in {p.name for p in _files("shell script")}
    for drop_in in _files("systemd drop-in"):
        instance = re.fullmatch(r"fleetctl-vehicle@(.+)\.service\.d", drop_in.parent.name).group(1)
        cfg = load_vehicle_config(DEPLOY / "vehicles" / f"{instance}.toml")  # the instance is a shipped vehicle
        unit = parse_unit(drop_in)
        (requires,) = unit["Unit"]["Requires"]
        assert requires == f"fleetctl-can@{cfg.driver['bus']['channel']}.service"
        assert unit["Unit"]["After"] == [requires]


def _installed_here(text: str) -> str:
    """The unit as it would be with fleetctl installed from this checkout: systemd-analyze checks ExecStart exists."""
    fleetctl = Path(sys.executable).with_name("fleetctl")
    return text.replace("/opt/fleetctl/.venv/bin/fleetctl", str(fleetctl)).replace("/opt/fleetctl/deploy", str(DEPLOY))


@pytest.mark.skipif(shutil.which("systemd-analyze") is None, reason="systemd-analyze not installed (apt-get install systemd)")
def test_systemd_analyze_verify_accepts_the_units(tmp_path):
    for p in UNITS.values():
        (tmp_path / p.name).write_text(_installed_here(p.read_text()))
    instances = [str(tmp_path / n.replace("@.", "@odrive-can0." if "vehicle" in n else "@can0.")) for n in UNITS]
    res = subprocess.run(["systemd-analyze", "verify", "--man=no", *instances], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert res.returncode == 0 and not res.stderr.strip() and not res.stdout.strip(), res.stderr + res.stdout  # warnings too


# ------------------------------------------------------------------ vehicle and Zenoh configs
@pytest.mark.parametrize("path", _files("vehicle config"), ids=lambda p: p.name)
def test_vehicle_configs_load_and_their_driver_tables_validate(path):
    cfg = load_vehicle_config(path)
    from_table(DRIVER_SETTINGS[cfg.driver_type], cfg.driver_table, source=str(path))  # without opening the hardware
    if cfg.zenoh.config_file:
        _load_zenoh_config(cfg.path(cfg.zenoh.config_file))


def _load_zenoh_config(path):
    """Every shipped Zenoh config loads, except the vehicle template, which must be
    refused until this vehicle's generated credentials are filled in (docs/security.md)."""
    if path.resolve() == (ROOT / "deploy" / "zenoh" / "vehicle.json5").resolve():
        with pytest.raises(ZenohConfigError, match="placeholder"):
            config_from_file(path)
    else:
        config_from_file(path)


def test_the_examples_cover_serial_and_udp_mavlink_and_can():
    drivers = {}
    for path in _files("vehicle config"):
        cfg = load_vehicle_config(path)
        drivers.setdefault(cfg.driver_type, []).append(cfg.driver_table)
    urls = [t["url"] for t in drivers["mavlink"]]
    assert any(u.startswith("/dev/") for u in urls) and any(u.startswith("udp") for u in urls)
    assert [t["bus"]["channel"] for t in drivers["odrive-can"]] == ["can0"]


@pytest.mark.parametrize("path", _files("zenoh config"), ids=lambda p: p.name)
def test_zenoh_configs_load(path):
    _load_zenoh_config(path)  # multicast scouting off, explicit endpoints, authenticated, no listening on every interface


# ------------------------------------------------------------------ mavlink-router
def test_mavlink_router_config_parses_and_serves_the_vehicle_program_on_loopback():
    (path,) = _files("mavlink-router config")
    ini = configparser.ConfigParser(inline_comment_prefixes=None, interpolation=None)
    ini.optionxform = str  # keys as written (mavlink-router is case-insensitive, the test need not be)
    ini.read_string(path.read_text())
    assert ini["General"]["TcpServerPort"] == "0"  # its TCP server would listen on every interface
    uarts = [s for s in ini.sections() if s.startswith("UartEndpoint ")]
    udps = [s for s in ini.sections() if s.startswith("UdpEndpoint ")]
    assert set(ini.sections()) == {"General", *uarts, *udps} and uarts and udps
    for s in uarts:
        assert ini[s]["Device"].startswith("/dev/") and int(ini[s]["Baud"]) in {57600, 115200, 460800, 921600, 1500000}
    for s in udps:
        assert ini[s]["Mode"] in {"Server", "Normal"} and 1 <= int(ini[s]["Port"]) <= 65535
        ipaddress.ip_address(ini[s]["Address"])
    (server,) = [ini[s] for s in udps if ini[s]["Mode"] == "Server"]
    assert ipaddress.ip_address(server["Address"]).is_loopback
    # the url the comment tells the vehicle program to use is a valid MavlinkSettings url for that endpoint
    url = f"udpout:{server['Address']}:{server['Port']}"
    assert url in path.read_text()
    MavlinkSettings(url=url)


# ------------------------------------------------------------------ CAN bring-up
@pytest.mark.parametrize("path", _files("shell script"), ids=lambda p: p.name)
def test_shell_scripts_parse_and_are_executable(path):
    assert subprocess.run(["bash", "-n", str(path)], capture_output=True, timeout=10).returncode == 0
    assert os.access(path, os.X_OK)


def _can_up(tmp_path, *args, env=None):
    """Run can-up.sh with `ip` replaced by a recorder (no SocketCAN here)."""
    log = tmp_path / "ip.log"
    fake = tmp_path / "bin" / "ip"
    fake.parent.mkdir(exist_ok=True)
    fake.write_text(f'#!/usr/bin/env bash\necho "$*" >> {log}\n')
    fake.chmod(0o755)
    run_env = {**os.environ, "PATH": f"{fake.parent}:{os.environ['PATH']}", **(env or {})}
    res = subprocess.run(["bash", str(DEPLOY / "can" / "can-up.sh"), *args], capture_output=True, text=True, env=run_env, timeout=10)
    return res, (log.read_text().splitlines() if log.exists() else [])


def test_can_up_sets_1_mbit_and_restart_ms(tmp_path):
    res, calls = _can_up(tmp_path)
    assert res.returncode == 0, res.stderr
    assert calls == ["link set can0 down", "link set can0 type can bitrate 1000000 restart-ms 100",
                     "link set can0 txqueuelen 1000", "link set can0 up"]


@pytest.mark.parametrize("args, env", [(["can0; reboot"], None), (["can0"], {"BITRATE": "2000000"}), (["can0"], {"BITRATE": "fast"})])
def test_can_up_refuses_bad_input_before_touching_the_interface(tmp_path, args, env):
    res, calls = _can_up(tmp_path, *args, env=env)
    assert res.returncode == 2 and calls == [] and res.stderr.count("\n") == 1
