"""Controller and tools on different hosts (issue 4 item 5, issue 6 item 4; docs/deployment.md).

Two "hosts" are two network namespaces made for each test, ``ctl`` (10.200.0.1) and ``tools``
(10.200.0.2), joined by a veth pair created directly inside them: the pair never exists in this
host's own namespace, nothing touches the host's interfaces or routes, and a namespace has no
other way out, so no packet can leave the host. The controller and sim-plant run together in
``ctl`` on udp_loopback (that namespace's own loopback); the tools run in ``tools`` and reach the
controller over TCP (or TLS) across the veth. Everything is removed at the end, also on failure.

Needs root (network namespaces) and iproute2; the access-control cases also need openssl (a
throwaway CA and certificates in the test's tmp folder). Otherwise the cases skip, saying why.
"""
from __future__ import annotations

import json
import os
import secrets
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from rtexo.fields import STATE_FIELDS

pytestmark = pytest.mark.realtime     # conftest: run once more after a failure during a host stall

ROOT = Path(__file__).resolve().parents[1]
CONFIG = ROOT / "config"
PY = sys.executable
BUS = "udp_loopback:239.74.163.2"
CTL_IP, TOOLS_IP = "10.200.0.1", "10.200.0.2"
CTL_EP, PLANT_EP = f"tcp/{CTL_IP}:7447", f"tcp/{CTL_IP}:7448"
PLACEHOLDER = "192.0.2.10"                       # the address the example configs ask users to edit
TLS_DIR = "/etc/rtexo/tls/"                      # the certificate folder they name
SS = shutil.which("ss") is not None              # iproute2's socket lister, for one extra check


def _ip(*args: str, check: bool = True) -> subprocess.CompletedProcess:
    return subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10, check=check)


def _why_no_netns() -> str | None:
    if sys.platform != "linux":
        return "network namespaces are Linux only"
    if os.geteuid() != 0:
        return "needs root: it creates two network namespaces joined by a veth pair"
    if shutil.which("ip") is None:
        return "needs iproute2's `ip` to create network namespaces"
    probe = f"rtxprobe{secrets.token_hex(3)}"
    made = _ip("netns", "add", probe, check=False)
    if made.returncode != 0:
        return f"`ip netns add` fails here: {made.stderr.strip()}"
    _ip("netns", "del", probe, check=False)
    return None


class Hosts:
    """Two namespaces joined by a veth pair; the processes started in them."""

    def __init__(self):
        tag = secrets.token_hex(3)                   # unique per run; interface names <= 15 chars
        self.ctl, self.tools = f"rtx{tag}c", f"rtx{tag}t"
        self.ctl_if, self.tools_if = f"rtx{tag}a", f"rtx{tag}b"
        self.procs: list[subprocess.Popen] = []
        self.made: list[str] = []

    def create(self) -> None:
        for ns in (self.ctl, self.tools):
            _ip("netns", "add", ns)
            self.made.append(ns)
        # both ends are created inside the namespaces: the host's own namespace never sees them
        _ip("link", "add", self.ctl_if, "netns", self.ctl, "type", "veth",
            "peer", "name", self.tools_if, "netns", self.tools)
        for ns, dev, addr in ((self.ctl, self.ctl_if, CTL_IP), (self.tools, self.tools_if, TOOLS_IP)):
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", dev, "up")
        deadline = time.monotonic() + 5
        while not all(self._up(ns, dev) for ns, dev in ((self.ctl, self.ctl_if), (self.tools, self.tools_if))):
            assert time.monotonic() < deadline, "the veth pair between the namespaces does not come up"
            time.sleep(0.02)

    @staticmethod
    def _up(ns: str, dev: str) -> bool:
        return json.loads(_ip("-n", ns, "-j", "link", "show", "dev", dev).stdout)[0].get("operstate") == "UP"

    def start(self, ns: str, *argv: str) -> subprocess.Popen:
        proc = subprocess.Popen(["ip", "netns", "exec", ns, *argv], cwd=ROOT, stdout=subprocess.DEVNULL,
                                stderr=subprocess.PIPE, text=True)
        self.procs.append(proc)
        return proc

    def run(self, ns: str, *argv: str) -> subprocess.CompletedProcess:
        return subprocess.run(["ip", "netns", "exec", ns, *argv], cwd=ROOT, capture_output=True, timeout=30)

    def tx_bytes(self, ns: str, dev: str) -> int:
        info = json.loads(_ip("-n", ns, "-s", "-j", "link", "show", "dev", dev).stdout)
        return int(info[0]["stats64"]["tx"]["bytes"])

    def destroy(self) -> None:
        for proc in self.procs:                      # only what this test started, by its pid
            if proc.poll() is None:
                proc.kill()
        for proc in self.procs:
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                pass
        if self.made:
            _ip("-n", self.ctl, "link", "del", self.ctl_if, check=False)   # takes its peer with it
        for ns in reversed(self.made):
            _ip("netns", "del", ns, check=False)
        self.made.clear()


@pytest.fixture
def hosts():
    why = _why_no_netns()
    if why:
        pytest.skip(why)
    h = Hosts()
    try:
        try:
            h.create()
        except subprocess.CalledProcessError as exc:       # e.g. no veth support in this kernel
            pytest.skip(f"cannot build the two namespaces here: {' '.join(exc.cmd)}: {exc.stderr.strip()}")
        yield h
    finally:
        h.destroy()
        left = _ip("netns", "list").stdout
        assert h.ctl not in left and h.tools not in left, f"namespaces left behind: {left}"


def _plant(h: Hosts, *extra: str) -> subprocess.Popen:
    return h.start(h.ctl, PY, "-m", "sim_plant", "run", "--bus", BUS, "--quiet", *extra)


def _controller(h: Hosts, zenoh_config: Path, stats: Path, *extra: str) -> subprocess.Popen:
    return h.start(h.ctl, PY, "-m", "rtexo", "run", "--bus", BUS, "--duration", "3", "--zenoh", str(zenoh_config),
                   "--stats", str(stats), "--quiet", *extra)


def _tool(*argv: str) -> list[str]:
    return [PY, "-m", "rtexo_tools.telemetry", *argv]


def _wait(proc: subprocess.Popen, timeout: float) -> tuple[int, str]:
    try:
        _, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
        pytest.fail(f"{proc.args[3:6]} did not finish within {timeout:g} s: {err[-2000:]}")
    return proc.returncode, err


def _stop(proc: subprocess.Popen) -> tuple[int, str]:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    return _wait(proc, 15)


# ----------------------------------------------------------------------------------------------
# the example configs (no root needed)


def test_multihost_examples_never_scout_and_ask_for_the_address_to_be_edited():
    from rtexo.telemetry import _get, session_config
    examples = sorted(CONFIG.glob("zenoh-multihost-*.json5"))
    assert {p.name for p in examples} == {"zenoh-multihost-controller.json5", "zenoh-multihost-tools.json5",
                                          "zenoh-multihost-controller-secure.json5",
                                          "zenoh-multihost-tools-secure.json5"}
    for path in examples:
        conf = session_config("tools", str(path))          # rtexo accepts it: it never scouts
        assert _get(conf, "scouting/multicast/enabled") is False and _get(conf, "scouting/gossip/enabled") is False
        endpoints = (_get(conf, "listen/endpoints") or []) + (_get(conf, "connect/endpoints") or [])
        assert endpoints and all(PLACEHOLDER in ep for ep in endpoints), (path.name, endpoints)
        secure = "secure" in path.name
        assert all(ep.startswith("tls/" if secure else "tcp/") for ep in endpoints), (path.name, endpoints)
        if secure:
            assert _get(conf, "transport/link/protocols") == ["tls"]
            assert _get(conf, "transport/link/tls/enable_mtls") is True
    acl = _get(session_config("controller", str(CONFIG / "zenoh-multihost-controller-secure.json5")), "access_control")
    assert acl["enabled"] is True and acl["default_permission"] == "deny"


# ----------------------------------------------------------------------------------------------
# multi-host recording over TCP


def test_a_recorder_on_another_host_records_every_sample_over_tcp(hosts, tmp_path):
    out, rec_stats, ctl_stats = tmp_path / "run.mcap", tmp_path / "rec.json", tmp_path / "ctl.json"
    # the tools host first: the recorder waits for the controller to appear
    recorder = hosts.start(hosts.tools, *_tool("record", "--out", str(out), "--stats", str(rec_stats), "--quiet",
                                               "--zenoh", str(CONFIG / "zenoh-multihost-tools.json5"),
                                               "--connect", CTL_EP, PLANT_EP))
    plant = _plant(hosts, "--zenoh-listen", PLANT_EP)
    time.sleep(1.0)
    ctl = _controller(hosts, CONFIG / "zenoh-multihost-controller.json5", ctl_stats,
                      "--zenoh-listen", CTL_EP, "--wait-subscriber", "10")
    listening = b""
    deadline = time.monotonic() + 10
    while (SS and f"pid={ctl.pid},".encode() not in listening and time.monotonic() < deadline
           and ctl.poll() is None):
        time.sleep(0.1)
        listening = hosts.run(hosts.ctl, "ss", "-Htlnp").stdout
    code, err = _wait(ctl, 30)
    time.sleep(0.5)                                  # the last batch is on its way across the veth
    rec_code, rec_err = _stop(recorder)
    _stop(plant)

    assert code == 0, err[-2000:]
    assert rec_code == 0, rec_err[-2000:]
    if SS:      # the controller listened on its "robot network" address only, not on every interface
        mine = [line for line in listening.decode().splitlines() if f"pid={ctl.pid}," in line]
        assert mine and all(f"{CTL_IP}:7447" in line for line in mine), listening.decode()
    published = json.loads(ctl_stats.read_text())["publish"]
    stats = json.loads(rec_stats.read_text())
    assert published["samples"] >= 3000                            # 3 s of RUNNING at 1 kHz, and more
    assert stats["state"]["samples"] == published["samples"], stats
    assert stats["state"]["lost"] == 0 and stats["state"]["first_seq"] == 0, stats
    assert stats["truth"]["samples"] > 2000 and stats["truth"]["lost"] == 0, stats
    assert stats["timing"] >= 2 and stats["events"] >= 1, stats
    from rtexo.recording import count_sequence_gaps, read_run
    run = read_run(out)
    assert len(run.state) == published["samples"] and count_sequence_gaps(out) == 0
    k = run.column("k")
    assert (k[1:] > k[:-1]).all()                 # in cycle order (k skips only the cycles the loop skipped)
    # and it did cross the veth (the only way between the namespaces): at least the samples' doubles
    assert hosts.tx_bytes(hosts.ctl, hosts.ctl_if) > 8 * len(STATE_FIELDS) * published["samples"]


# ----------------------------------------------------------------------------------------------
# access control: only the authorised peer's e-stop reaches the controller


@pytest.fixture(scope="module")
def pki(tmp_path_factory):
    """A throwaway CA; the controller's certificate (for 10.200.0.1) and two clients': the
    authorised e-stop station (CN estop-station) and a recorder (CN rtexo-recorder)."""
    if shutil.which("openssl") is None:
        pytest.skip("needs openssl to make the test's CA and certificates")
    d = tmp_path_factory.mktemp("pki")

    def openssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=30)

    ec = ("-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:P-256", "-nodes")
    openssl("req", "-x509", *ec, "-keyout", "ca.key", "-out", "ca.pem", "-days", "1", "-subj", "/CN=rtexo test CA",
            "-addext", "basicConstraints=critical,CA:TRUE", "-addext", "keyUsage=critical,keyCertSign,cRLSign")
    for name, cn, ext in (("controller", "rtexo-controller", f"extendedKeyUsage=serverAuth\nsubjectAltName=IP:{CTL_IP}"),
                          ("estop-station", "estop-station", "extendedKeyUsage=clientAuth"),
                          ("recorder", "rtexo-recorder", "extendedKeyUsage=clientAuth")):
        openssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={cn}")
        (d / f"{name}.ext").write_text(f"basicConstraints=CA:FALSE\nkeyUsage=critical,digitalSignature\n{ext}\n")
        openssl("x509", "-req", "-in", f"{name}.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial",
                "-out", f"{name}.pem", "-days", "1", "-extfile", f"{name}.ext")
    return d


def _secure_configs(pki: Path, out: Path) -> dict[str, Path]:
    """The shipped secure examples with their placeholders filled in, as a user would edit them."""
    paths = {}
    for role, example, identity in (("controller", "zenoh-multihost-controller-secure.json5", None),
                                    ("estop-station", "zenoh-multihost-tools-secure.json5", "estop-station"),
                                    ("recorder", "zenoh-multihost-tools-secure.json5", "recorder")):
        text = (CONFIG / example).read_text()
        assert PLACEHOLDER in text and TLS_DIR in text
        if identity:
            text = text.replace(f"{TLS_DIR}client.", f"{pki}/{identity}.")
        paths[role] = out / f"{role}.json5"
        paths[role].write_text(text.replace(TLS_DIR, f"{pki}/").replace(PLACEHOLDER, CTL_IP))
    return paths


def _estop(h: Hosts, config: Path, reason: str, *extra: str) -> subprocess.Popen:
    return h.start(h.tools, *_tool("estop", "--zenoh", str(config), "--reason", reason, *extra))


def test_b_estop_from_an_unauthorised_peer_never_reaches_the_controller(hosts, pki, tmp_path):
    """The recorder host's certificate (CN rtexo-recorder) may receive the telemetry, over mutual
    TLS, but its e-stop is dropped by zenoh's access control; a peer without TLS gets nothing."""
    confs = _secure_configs(pki, tmp_path)
    out, rec_stats, ctl_stats = tmp_path / "run.mcap", tmp_path / "rec.json", tmp_path / "ctl.json"
    recorder = hosts.start(hosts.tools, *_tool("record", "--out", str(out), "--stats", str(rec_stats), "--quiet",
                                               "--zenoh", str(confs["recorder"])))
    plant = _plant(hosts, "--no-telemetry")
    time.sleep(1.0)
    ctl = _controller(hosts, confs["controller"], ctl_stats, "--wait-subscriber", "10")
    # the same certificate in another process: its session opens, it sees the controller's e-stop
    # subscriber and sends; the controller's zenoh drops the put before rtexo sees it
    intruder = _estop(hosts, confs["recorder"], "from the recorder host", "--timeout", "4")
    # a peer without TLS cannot even open a session: the controller accepts mutual TLS only
    plain = hosts.start(hosts.tools, *_tool("estop", "--zenoh", str(CONFIG / "zenoh-multihost-tools.json5"),
                                            "--connect", CTL_EP, "--timeout", "1.5"))
    intruder_code, intruder_err = _wait(intruder, 40)
    plain_code, plain_err = _wait(plain, 15)
    code, err = _wait(ctl, 30)
    time.sleep(0.5)
    rec_code, rec_err = _stop(recorder)
    _stop(plant)

    # the intruder's put leaves it, the controller's access control drops it, and estop says so
    assert intruder_code == 1 and "did not confirm" in intruder_err, intruder_err[-2000:]
    assert plain_code == 1 and "no controller subscribed" in plain_err, plain_err[-2000:]
    assert code == 0, err[-2000:]                                   # ran its 3 s and stopped cleanly
    stats = json.loads(ctl_stats.read_text())
    assert stats["final_state"] == "STOPPED" and not stats["fault"], stats["fault"]
    assert stats["estop_at"] is None                                # the loop never took an e-stop
    # default deny still lets the telemetry through: every sample, over TLS
    assert rec_code == 0, rec_err[-2000:]
    rec = json.loads(rec_stats.read_text())
    assert rec["state"]["samples"] == stats["publish"]["samples"] >= 3000, rec
    assert rec["state"]["lost"] == 0 and rec["state"]["first_seq"] == 0, rec
    assert rec["timing"] >= 2 and rec["events"] >= 1, rec


def test_b_estop_from_the_authorised_peer_faults_the_controller(hosts, pki, tmp_path):
    confs = _secure_configs(pki, tmp_path)
    ctl_stats = tmp_path / "ctl.json"
    plant = _plant(hosts, "--no-telemetry")
    time.sleep(1.0)
    ctl = _controller(hosts, confs["controller"], ctl_stats, "--duration", "30")   # the e-stop ends it
    station = _estop(hosts, confs["estop-station"], "from the e-stop station", "--timeout", "20")
    station_code, station_err = _wait(station, 40)
    code, err = _wait(ctl, 60)
    _stop(plant)

    assert station_code == 0 and "confirmed" in station_err, station_err[-2000:]
    assert code == 1, err[-2000:]
    stats = json.loads(ctl_stats.read_text())
    assert "e-stop" in stats["fault"] and "from the e-stop station" in stats["fault"], stats["fault"]
    assert stats["estop_at"] is not None and stats["fault_at"] >= stats["estop_at"]
