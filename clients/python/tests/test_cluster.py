"""skidsim.campaign on a real Dask cluster: a ``dask scheduler`` and two ``dask worker`` processes
(one thread each), every worker in a Linux network namespace of its own where this machine allows
it (root and ``ip netns add``: a veth pair from each namespace to a bridge, addresses of a private
/24 that exists only in this machine's namespaces), else on loopback (also when
SKIDSIM_TEST_LOOPBACK=1 is set); the output says which. The cluster's outcomes must be the local
run's, row for row, also when a worker is killed mid-case."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any, Dict, Iterator, List, Optional, Tuple

import pytest

try:
    import distributed
except ImportError:  # in CI (which installs the `test` extra, with dask) a failure, not a skip
    if os.environ.get("CI"):
        raise
    pytest.skip("dask.distributed missing: pip install 'skidsim[cluster]'", allow_module_level=True)

from conftest import SCENARIOS
from skidsim import campaign as cp

PAPER = SCENARIOS / "paper.toml"
DISTURBED = SCENARIOS / "paper-disturbed.toml"

#: The cluster's /24 is 10.231.<x>.0/24 for the first <x> no interface or route of this machine uses.
NET = "10.231"
#: Seconds: each wait for the cluster (start-up, a case to be executing, a campaign).
READY_TIMEOUT = 90.0
CAMPAIGN_TIMEOUT = 300.0
_CLUSTERS = itertools.count()  # the namespaces' and interfaces' names differ between fixtures


def _ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=30)


class Namespaces:
    """A bridge with the /24's .1 in the root namespace and one namespace per worker, joined to
    the bridge by a veth pair, holding .11, .12, ... and a loopback that is up."""

    def __init__(self, n: int) -> None:
        tag = f"{os.getpid() % 10000}{next(_CLUSTERS)}"
        self.bridge = f"skbr{tag}"
        self.names = [f"skidsim-test-{tag}-w{i}" for i in range(n)]
        self.veths = [f"skh{tag}w{i}" for i in range(n)]
        used = subprocess.run(["ip", "-4", "-o", "addr"], capture_output=True, text=True).stdout + \
            subprocess.run(["ip", "-4", "route"], capture_output=True, text=True).stdout
        x = next(x for x in range(1 + os.getpid() % 200, 256) if f"{NET}.{x}." not in used)
        self.gateway = f"{NET}.{x}.1"
        self.hosts = [f"{NET}.{x}.{11 + i}" for i in range(n)]
        self.subnet = f"{NET}.{x}.0/24"
        self.made: List[str] = []
        try:
            _ip("link", "add", self.bridge, "type", "bridge")
            self.made.append("bridge")
            _ip("addr", "add", f"{self.gateway}/24", "dev", self.bridge)
            _ip("link", "set", self.bridge, "up")
            for ns, veth, host in zip(self.names, self.veths, self.hosts):
                _ip("netns", "add", ns)
                self.made.append(ns)
                _ip("link", "add", veth, "type", "veth", "peer", "name", "eth0", "netns", ns)
                _ip("link", "set", veth, "master", self.bridge)
                _ip("link", "set", veth, "up")
                _ip("-n", ns, "addr", "add", f"{host}/24", "dev", "eth0")
                _ip("-n", ns, "link", "set", "eth0", "up")
                _ip("-n", ns, "link", "set", "lo", "up")  # skidsim run's services use loopback
        except BaseException:
            self.close()
            raise

    def prefix(self, i: int) -> List[str]:
        return ["ip", "netns", "exec", self.names[i]]

    def close(self) -> None:
        """Kills whatever still runs in the namespaces, deletes them (their veth ends, and so the
        pairs, with them) and the bridge."""
        for ns in [m for m in self.made if m != "bridge"]:
            pids = subprocess.run(["ip", "netns", "pids", ns], capture_output=True, text=True).stdout.split()
            for pid in pids:
                try:
                    os.kill(int(pid), signal.SIGKILL)
                except (ProcessLookupError, ValueError):
                    pass
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=30)
        for veth in self.veths:  # gone with its namespace, unless a process there still holds it
            subprocess.run(["ip", "link", "del", veth], capture_output=True, timeout=30)
        if "bridge" in self.made:
            subprocess.run(["ip", "link", "del", self.bridge], capture_output=True, timeout=30)
        self.made = []


def namespaces_or_why_not(n: int) -> Tuple[Optional[Namespaces], str]:
    if os.environ.get("SKIDSIM_TEST_LOOPBACK"):
        return None, "SKIDSIM_TEST_LOOPBACK is set"
    if os.geteuid() != 0:
        return None, "not root"
    if shutil.which("ip") is None:
        return None, "no `ip` command (iproute2)"
    try:
        return Namespaces(n), ""
    except (subprocess.CalledProcessError, subprocess.TimeoutExpired, StopIteration) as e:
        detail = getattr(e, "stderr", "") or str(e)
        return None, f"`ip` refused: {detail.strip()}"


def free_port(host: str) -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclasses.dataclass
class Proc:
    name: str
    proc: subprocess.Popen[bytes]
    log: Path

    def tail(self) -> str:
        return self.log.read_text(errors="replace")[-3000:] if self.log.exists() else ""

    def kill(self) -> None:
        try:
            os.killpg(self.proc.pid, signal.SIGKILL)  # the nanny and its worker process
        except ProcessLookupError:
            pass


@dataclasses.dataclass
class Cluster:
    address: str
    client: "distributed.Client"
    workers: List[Proc]
    hosts: List[str]  # the workers' addresses' hosts, in order
    where: str
    subnet: Optional[str]

    def worker_of(self, address: str) -> Proc:
        """The worker process that the scheduler knows at ``address``."""
        name = self.client.scheduler_info(n_workers=-1)["workers"][address]["name"]
        return next(w for w in self.workers if w.name == name)


def _start(name: str, cmd: List[str], tmp: Path, env: Dict[str, str]) -> Proc:
    log = tmp / f"{name}.log"
    with open(log, "wb") as f:
        p = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=f, stderr=subprocess.STDOUT,
                             cwd=tmp, env=env, start_new_session=True)
    return Proc(name, p, log)


def _connect(address: str, procs: List[Proc]) -> "distributed.Client":
    """Polls the scheduler until both workers are there; fails with a log if a process exits."""
    deadline = time.monotonic() + READY_TIMEOUT
    client = None
    while True:
        for p in procs:
            if p.proc.poll() is not None:
                pytest.fail(f"{p.name} exited with {p.proc.returncode} before the cluster was up:\n{p.tail()}")
        if time.monotonic() > deadline:
            pytest.fail(f"the cluster at {address} was not up after {READY_TIMEOUT} s:\n"
                        + "\n".join(f"--- {p.name}\n{p.tail()}" for p in procs))
        try:
            if client is None:
                client = distributed.Client(address, timeout=2, set_as_default=False)
            client.wait_for_workers(2, timeout=1)
            return client
        except (OSError, TimeoutError):
            continue


@pytest.fixture
def cluster(tmp_path: Path, bin_dir: Path, capsys: pytest.CaptureFixture[str]) -> Iterator[Cluster]:
    nets, why = namespaces_or_why_not(2)
    where = (f"each worker in its own network namespace ({', '.join(nets.names)}; veth pairs to "
             f"bridge {nets.bridge}, {nets.subnet})" if nets else f"on loopback ({why}: no network namespaces)")
    with capsys.disabled():
        print(f"\n[test_cluster] Dask workers {where}")
    host = nets.gateway if nets else "127.0.0.1"
    address = f"tcp://{host}:{free_port(host)}"
    env = {**os.environ, "SKIDSIM_BIN_DIR": str(bin_dir),
           "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": str(cp.ALLOWED_FAILURES)}
    dask = [sys.executable, "-m", "dask"]
    procs: List[Proc] = []
    client = None
    try:
        procs.append(_start("scheduler", [*dask, "scheduler", "--host", host, "--port", address.rsplit(":", 1)[1],
                                          "--no-dashboard"], tmp_path, env))
        for i in range(2):
            (tmp_path / f"w{i}").mkdir()
            cmd = [*(nets.prefix(i) if nets else []), *dask, "worker", address,
                   "--host", nets.hosts[i] if nets else "127.0.0.1", "--name", f"w{i}",
                   "--nthreads", "1", "--nworkers", "1", "--no-dashboard", "--death-timeout", "60",
                   "--local-directory", str(tmp_path / f"w{i}")]
            procs.append(_start(f"w{i}", cmd, tmp_path, env))
        client = _connect(address, procs)
        yield Cluster(address, client, procs[1:], nets.hosts if nets else ["127.0.0.1"] * 2, where,
                      nets.subnet if nets else None)
    finally:
        if client is not None:
            client.close(timeout=10)
        for p in procs:
            p.kill()
        for p in procs:
            try:
                p.proc.wait(timeout=30)
            except subprocess.TimeoutExpired:
                pass
        if nets is not None:
            nets.close()


def comparable(rows: List[Dict[str, str]]) -> Dict[str, Dict[str, str]]:
    """outcomes.csv by case, without wall time, and with the campaign's token taken out of the run
    ids (``<campaign>-<pid>-<ns>-<case>``): the rest must be equal between two runs."""
    out = {}
    for r in rows:
        r = {k: v for k, v in r.items() if k not in ("wall_seconds", "steps_per_second")}
        if r["run_id"]:
            name, _pid, _ns, case = r["run_id"].split("-", 3)
            assert case == r["case"], r["run_id"]
            r["run_id"] = f"{name}-{case}"
        out[r["case"]] = r
    return out


def assert_same_outcomes(local: Path, remote: Path) -> Dict[str, Dict[str, str]]:
    a, b = comparable(cp.read_outcomes(local)), comparable(cp.read_outcomes(remote))
    assert list(a) == list(b)
    for case in a:
        assert a[case] == b[case], case
        assert a[case]["digest"] and a[case]["as_expected"] == "True", a[case]
    assert cp.same_outcomes(local, remote) == []
    return a


def in_process(tmp_path: Path) -> cp.Campaign:
    return cp.campaign_from_dict({
        "name": "cl", "mode": "in-process", "timeout": 120.0, "duration": 3.0,
        "scenarios": [{"name": "disturbed", "path": str(DISTURBED)}],
        "faults": [
            {"name": "none"},
            {"name": "loss-20", "tables": [{"kind": "link-loss", "link": "state", "probability": 0.2, "seed": 7, "from": 0.0}]},
            {"name": "noise", "tables": [{"kind": "sensor-noise", "measurement": "x", "sigma": 0.05, "seed": 3, "from": 0.5}]},
            # 20 ms of control delay from 1 s: the loop diverges (a failed case, the same on both)
            {"name": "delay", "tables": [{"kind": "link-delay", "link": "control", "steps": 20, "from": 1.0}],
             "expect": "failed"},
        ],
    }, tmp_path)


DISTRIBUTED = """name = "cd"
mode = "distributed"
timeout = 120.0
duration = {duration}
checkpoint_every = 0.5

[[scenarios]]
name = "paper"
path = "{paper}"

[[faults]]
name = "none"

[[faults]]
name = "{second}"
{second_body}
"""


def distributed_campaign(path: Path, duration: float, kill: bool) -> Path:
    second, body = (("kill", 'kill = ["plant-service@1.0"]') if kill else
                    ("loss-5", '[[faults.tables]]\nkind = "link-loss"\nlink = "state"\n'
                               'probability = 0.05\nseed = 7\nfrom = 0.0'))
    path.write_text(DISTRIBUTED.format(duration=duration, paper=PAPER, second=second, second_body=body))
    return path


def workers_of(lines: List[str]) -> Dict[str, str]:
    """case → the worker address of its progress line (``... (1.2 s on tcp://h:p)``)."""
    return {l.split("] ", 1)[1].split(":", 1)[0]: l.rsplit(" on ", 1)[1].rstrip(")") for l in lines}


def test_the_cluster_gives_the_local_outcomes(tmp_path: Path, bin_dir: Path, cluster: Cluster) -> None:
    c = in_process(tmp_path)
    local = cp.run_campaign(c, tmp_path / "local", jobs=2, skidsim=bin_dir / "skidsim", plot=False, progress=None)
    lines: List[str] = []
    started = time.monotonic()
    remote = cp.run_campaign(c, tmp_path / "cluster", client=cluster.client, plot=False, progress=lines.append)
    print(f"4 in-process cases on the cluster: {time.monotonic() - started:.1f} s")
    rows = assert_same_outcomes(local.outcomes_csv, remote.outcomes_csv)
    assert len({r["digest"] for r in rows.values()}) == 4  # the faults change the runs
    assert "diverged" in rows["disturbed_delay"]["error"] and rows["disturbed_delay"]["completed"] == "False"

    # every case ran on a worker of this cluster, both workers ran some, and in namespaces the
    # workers' addresses are the namespaces'
    ran_on = workers_of(lines)
    assert sorted(ran_on) == sorted(rows) and all(o.worker for o in remote.outcomes)
    known = set(cluster.client.scheduler_info(n_workers=-1)["workers"])
    assert set(ran_on.values()) == known and len(known) == 2, (ran_on, known)
    if cluster.subnet:
        assert {a.split("//")[1].rsplit(":", 1)[0] for a in known} == set(cluster.hosts)

    # the case's files came back from the worker: the same samples, summary digest and scenario
    for case in rows:
        here, there = tmp_path / "local" / "cases" / case, tmp_path / "cluster" / "cases" / case
        assert (there / "run" / "samples.parquet").read_bytes() == (here / "run" / "samples.parquet").read_bytes()
        assert (there / "scenario.toml").read_text() == (here / "scenario.toml").read_text()
        assert json.loads((there / "run" / "summary.json").read_text())["digest"] == rows[case]["digest"]
        first_line = [(d / "skidsim.log").read_text().splitlines()[0] for d in (here, there)]
        assert first_line[0] == first_line[1] and first_line[0].startswith("paper-disturbed: ")

    # a distributed campaign (a plant killed and recovered) from the command line
    f = distributed_campaign(tmp_path / "d.toml", 3.0, kill=True)
    d_local = cp.run_campaign(cp.load_campaign(f), tmp_path / "d-local", jobs=2, skidsim=bin_dir / "skidsim",
                              plot=False, progress=None)
    cli = subprocess.run([sys.executable, "-m", "skidsim.campaign", str(f), "--out", str(tmp_path / "d-cluster"),
                          "--scheduler", cluster.address, "--no-plot"],
                         capture_output=True, text=True, timeout=CAMPAIGN_TIMEOUT,
                         env={**os.environ, "SKIDSIM_BIN_DIR": str(bin_dir)})
    assert cli.returncode == 0, cli.stdout + cli.stderr
    assert sorted(workers_of([l for l in cli.stdout.splitlines() if l.startswith("[")])) == ["paper_kill", "paper_none"]
    d_rows = assert_same_outcomes(d_local.outcomes_csv, tmp_path / "d-cluster" / "outcomes.csv")
    assert d_rows["paper_kill"]["recovered"] == "True" and d_rows["paper_kill"]["digest"] == d_rows["paper_none"]["digest"]
    # the kill at 1 s was forked from the undisturbed case's checkpoint there, on the cluster too:
    # its task took the base's result (its folder) wherever that ran
    assert d_rows["paper_kill"]["forked_from"] == "paper_none @ 1 s" and d_rows["paper_none"]["forked_from"] == ""
    assert "forks: 1 of 2 cases forked from a shared prefix\n  from paper_none @ 1 s: paper_kill" in cli.stdout
    assert "at its checkpoint of step 1000 " in (tmp_path / "d-cluster" / "cases" / "paper_kill" / "skidsim.log").read_text()
    assert (tmp_path / "d-cluster" / "cases" / "paper_none" / "run" / "checkpoints" / "step-1000.bin").is_file()

    # wrong use: --jobs with a cluster; a worker without the binary (named in the error)
    with pytest.raises(cp.CampaignError, match="--jobs applies to a local run"):
        cp.run_campaign(c, tmp_path / "x", jobs=2, client=cluster.client)
    with pytest.raises(cp.CampaignError, match=r"worker tcp://.*: /nowhere/skidsim is not an executable file"):
        cp.run_campaign(c, tmp_path / "y", skidsim="/nowhere/skidsim", client=cluster.client, progress=None)


def _processes_with(text: str) -> List[int]:
    """The live processes (zombies apart) whose command line holds ``text``."""
    found = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                if text.encode() in (d / "cmdline").read_bytes() and \
                        (d / "stat").read_text().rsplit(")", 1)[1].split()[0] != "Z":
                    found.append(int(d.name))
            except OSError:
                pass
    return found


def test_a_worker_killed_mid_case_has_its_case_run_again(tmp_path: Path, bin_dir: Path, cluster: Cluster) -> None:
    c = cp.load_campaign(distributed_campaign(tmp_path / "k.toml", 40.0, kill=False))  # ~5 s a case
    local = cp.run_campaign(c, tmp_path / "local", jobs=2, skidsim=bin_dir / "skidsim", plot=False, progress=None)

    result: Dict[str, Any] = {}

    def run() -> None:
        try:
            result["ok"] = cp.run_campaign(c, tmp_path / "cluster", client=cluster.client, plot=False,
                                           progress=None)
        except BaseException as e:  # re-raised by the test below
            result["error"] = e

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    # the first case that the scheduler reports processing on a worker, and that worker reports
    # executing (not queued behind another)
    deadline = time.monotonic() + READY_TIMEOUT
    victim = key = None
    while victim is None:
        assert time.monotonic() < deadline, "no case was ever executing on a worker"
        assert thread.is_alive(), result  # the campaign must not finish before the kill
        for address, keys in cluster.client.processing().items():
            for k in keys:
                executing = cluster.client.run(
                    lambda dask_worker: [str(ts.key) for ts in dask_worker.state.executing], workers=[address])
                if str(k) in executing.get(address, []):
                    victim, key = address, str(k)
        if victim is None:
            time.sleep(0.05)  # polling the scheduler
    case = key.rsplit("-", 1)[1]  # type: ignore[union-attr]
    # a distributed case's task key is its run id, on the command lines of its processes: kill
    # the worker once they run (its guard, skidsim run, the services)
    while len(case_pids := _processes_with(str(key))) < 3:
        assert time.monotonic() < deadline, f"the processes of {key} never started"
        time.sleep(0.02)  # polling /proc
    cluster.worker_of(victim).kill()
    print(f"killed worker {victim} while it ran {case} (processes {case_pids})")
    # the case dies with its worker (its guard kills its process group), seconds before its end
    gone = time.monotonic() + 2.0
    while left := [p for p in case_pids if p in _processes_with(str(key))]:
        assert time.monotonic() < gone, f"processes {left} of {case} outlived their worker"
        time.sleep(0.02)  # polling /proc

    thread.join(CAMPAIGN_TIMEOUT)
    assert not thread.is_alive(), "the campaign did not finish after the worker was killed"
    if "error" in result:
        raise result["error"]
    remote: cp.CampaignResult = result["ok"]
    assert_same_outcomes(local.outcomes_csv, remote.outcomes_csv)
    rerun = next(o for o in remote.outcomes if o.case.name == case)
    assert rerun.worker and rerun.worker != victim  # run again on the other worker
    assert rerun.run_id == key


def _wait_for_running_cases(cluster: Cluster, n: int) -> List[str]:
    """The keys of ``n`` distributed cases whose processes run on the workers."""
    deadline = time.monotonic() + READY_TIMEOUT
    while True:
        keys = [str(k) for ks in cluster.client.processing().values() for k in ks]
        running = [k for k in keys if len(_processes_with(k)) >= 3]
        if len(running) >= n:
            return running
        assert time.monotonic() < deadline, f"not {n} cases running: {keys}"
        time.sleep(0.05)  # polling the scheduler and /proc


def test_stopping_the_campaign_kills_the_cases_on_the_workers(tmp_path: Path, cluster: Cluster) -> None:
    c = cp.load_campaign(distributed_campaign(tmp_path / "s.toml", 40.0, kill=False))
    result: Dict[str, Any] = {}
    thread = threading.Thread(target=lambda: result.update(ok=cp.run_campaign(
        c, tmp_path / "out", client=cluster.client, plot=False, progress=None)), daemon=True)
    thread.start()
    keys = _wait_for_running_cases(cluster, 2)
    # what run_campaign does on Ctrl-C or an error: set the campaign's stop Event
    prefix = keys[0].rsplit("-", 1)[0]
    distributed.Event(f"{prefix}-stop", client=cluster.client).set()
    stopped = time.monotonic()
    thread.join(CAMPAIGN_TIMEOUT)
    assert not thread.is_alive() and "ok" in result
    assert time.monotonic() - stopped < 10  # within the 2 s poll, not at the cases' end
    for o in result["ok"].outcomes:
        assert not o.completed and o.error == "stopped with the campaign (killed)", o
    assert not any(_processes_with(k) for k in keys)


def test_an_unreachable_scheduler_is_a_campaign_error_naming_it() -> None:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: nobody answers there
        started = time.monotonic()
        with pytest.raises(cp.CampaignError, match=f"cannot reach the Dask scheduler at tcp://127.0.0.1:{port} within 2"):
            cp.connect_scheduler(f"tcp://127.0.0.1:{port}", timeout=2)
        assert time.monotonic() - started < 20


def test_bench_prints_cases_per_hour_locally_and_on_two_workers(tmp_path: Path, bin_dir: Path) -> None:
    f = tmp_path / "b.toml"
    f.write_text(f'name = "b"\nmode = "in-process"\ntimeout = 60\nduration = 1.0\ncheckpoint_every = 0.5\n'
                 f'seeds = [1, 2]\n[[scenarios]]\nname = "paper"\npath = "{PAPER}"\n[[faults]]\nname = "none"\n'
                 f'[[faults]]\nname = "bias"\n[[faults.tables]]\nkind = "sensor-bias"\nmeasurement = "x"\n'
                 f'bias = 0.05\nfrom = 0.5\n')
    run = subprocess.run([sys.executable, "-m", "skidsim.campaign", str(f), "--out", str(tmp_path / "o"), "--bench"],
                         capture_output=True, text=True, timeout=CAMPAIGN_TIMEOUT,
                         env={**os.environ, "SKIDSIM_BIN_DIR": str(bin_dir)})
    assert run.returncode == 0, run.stdout + run.stderr
    out = run.stdout
    assert "4 cases, 2 of them forked" in out and "outcomes identical in all five tables" in out
    rates = [l for l in out.splitlines() if l.endswith("cases/h")]
    assert len(rates) == 3 and "local, no forks" in rates[0] and "local, forks" in rates[1], out
    assert "Dask cluster (2 workers, 2 threads, started here), forks" in rates[2], out
    assert all(float(l.split()[-2]) > 0 for l in rates)
    assert "x the cases per hour without (local)" in out and "from paper_none_s1 @ 0.5 s: paper_bias_s1" in out
    for d in ("local-no-forks", "local", "local-2", "local-no-forks-2", "cluster"):
        assert (tmp_path / "o" / d / "outcomes.csv").is_file()
