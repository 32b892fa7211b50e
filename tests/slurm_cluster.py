"""A one-node Slurm cluster on this machine for the tests: munged, slurmctld and slurmd started as
the current user from a temporary folder, and stopped again with every process they started.

:class:`SlurmCluster` writes a munge key and a minimal ``slurm.conf`` (no accounting, no cgroups:
``proctrack/linuxproc``, ``task/none``, ``select/cons_tres``; free TCP ports; the controller at
127.0.0.1), runs ``munged -F``, ``slurmctld -D`` and ``slurmd -D`` as subprocesses with
``SLURM_CONF`` pointing at the file, and waits until ``sinfo`` shows the node idle.
:meth:`SlurmCluster.stop` cancels every job, stops the daemons and kills what is left of the
processes whose environment names this cluster's folder (``slurmstepd``, a job's workers), returning
their command lines so a test can assert there were none. :func:`start_or_skip` is the fixture's
way in: it skips, with the reason and the daemons' log tails, where Slurm is absent or cannot start.
"""

from __future__ import annotations

import contextlib
import getpass
import os
import shutil
import signal
import socket
import subprocess
import tempfile
import time
from pathlib import Path

#: The programs the cluster needs (Debian packages slurm-wlm, slurm-client and munge).
PROGRAMS = ("munged", "slurmctld", "slurmd", "sbatch", "sinfo", "squeue", "scontrol", "scancel")

#: Seconds to wait for the node to become idle, and for jobs and daemons to end.
START_S = 60.0
STOP_S = 40.0


class SlurmUnavailable(RuntimeError):
    """The cluster cannot start here (the message says why, with the daemons' log tails)."""


def program(name: str) -> str | None:
    """The full path of ``name`` on ``PATH`` or in /usr/sbin, /sbin (where Debian puts the daemons)."""
    return shutil.which(name, path=os.pathsep.join([os.environ.get("PATH", ""), "/usr/sbin", "/sbin"]))


def missing_programs() -> list[str]:
    """The programs of :data:`PROGRAMS` that :func:`program` does not find."""
    return [p for p in PROGRAMS if program(p) is None]


def _free_ports(n: int) -> list[int]:
    socks = []
    try:
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind(("127.0.0.1", 0))
            socks.append(s)
        return [s.getsockname()[1] for s in socks]
    finally:
        for s in socks:
            s.close()


def _tail(path: Path, lines: int = 5) -> str:
    try:
        text = path.read_text(errors="replace").strip().splitlines()
    except OSError:
        return f"{path.name}: (no log)"
    return f"{path.name}: " + " | ".join(text[-lines:])


class SlurmCluster:
    """A one-node Slurm cluster (partition ``debug``, ``cpus`` CPUs) run from a temporary folder.

    Args:
        cpus: CPUs the node offers to jobs.
        memory_mb: the node's ``RealMemory`` (MB); jobs may ask for up to this much.
        kill_wait_s: Slurm's ``KillWait``: seconds between a cancelled job's SIGTERM and SIGKILL.
    """

    def __init__(self, cpus: int = 2, memory_mb: int = 4096, kill_wait_s: int = 5):
        self.cpus = int(cpus)
        self.memory_mb = int(memory_mb)
        self.kill_wait_s = int(kill_wait_s)
        self.root: Path | None = None
        self.conf: Path | None = None
        self.node = socket.gethostname().split(".")[0] or "localhost"
        self.user = getpass.getuser()
        self.env: dict[str, str] = {}
        self._daemons: dict[str, subprocess.Popen] = {}
        self.survivors: list[str] = []

    # ------------------------------------------------------------------ start
    def start(self) -> SlurmCluster:
        """Write the key and configuration, start the three daemons, wait for the idle node.

        Raises:
            SlurmUnavailable: a program is missing, a daemon exits, or the node is not idle within
                :data:`START_S` seconds (everything started is stopped first).
        """
        missing = missing_programs()
        if missing:
            raise SlurmUnavailable(f"Slurm is not installed here (missing {', '.join(missing)}; Debian: slurm-wlm, munge)")
        # a folder of its own, not pytest's: munged wants a socket folder others may enter
        self.root = Path(tempfile.mkdtemp(prefix="purkinfer-slurm-"))
        self.root.chmod(0o755)
        try:
            self._write_files()
            self._start_daemons()
            self._wait_idle()
        except BaseException:
            self.stop()
            raise
        return self

    def _write_files(self) -> None:
        root = self.root
        for sub in ("state", "spool", "log"):
            (root / sub).mkdir()
        key = root / "munge.key"
        key.write_bytes(os.urandom(1024))
        key.chmod(0o400)
        ctld_port, slurmd_port = _free_ports(2)
        self.conf = root / "slurm.conf"
        self.conf.write_text(
            "\n".join(
                [
                    "ClusterName=purkinfer-test",
                    f"SlurmctldHost={self.node}(127.0.0.1)",
                    f"SlurmctldPort={ctld_port}",
                    f"SlurmdPort={slurmd_port}",
                    f"SlurmUser={self.user}",
                    f"SlurmdUser={self.user}",
                    "AuthType=auth/munge",
                    f"AuthInfo=socket={root / 'munge.sock'}",
                    "CredType=cred/munge",
                    f"StateSaveLocation={root / 'state'}",
                    f"SlurmdSpoolDir={root / 'spool'}",
                    f"SlurmctldPidFile={root / 'slurmctld.pid'}",
                    f"SlurmdPidFile={root / 'slurmd.pid'}",
                    f"SlurmctldLogFile={root / 'log' / 'slurmctld.log'}",
                    f"SlurmdLogFile={root / 'log' / 'slurmd.log'}",
                    "SelectType=select/cons_tres",
                    "SelectTypeParameters=CR_Core",
                    "ProctrackType=proctrack/linuxproc",
                    "TaskPlugin=task/none",
                    "JobAcctGatherType=jobacct_gather/none",
                    "AccountingStorageType=accounting_storage/none",
                    "MpiDefault=none",
                    "SlurmdParameters=config_overrides",  # the node's CPUs/memory as written, whatever the machine
                    "ReturnToService=2",
                    f"KillWait={self.kill_wait_s}",
                    "MinJobAge=600",  # finished jobs stay visible to scontrol during the tests
                    f"NodeName={self.node} NodeAddr=127.0.0.1 CPUs={self.cpus} RealMemory={self.memory_mb} State=UNKNOWN",
                    f"PartitionName=debug Nodes={self.node} Default=YES MaxTime=INFINITE State=UP",
                    "",
                ]
            )
        )
        self.env = {**os.environ, "SLURM_CONF": str(self.conf)}

    def _spawn(self, name: str, argv: list[str]) -> None:
        out = open(self.root / "log" / f"{name}.out", "wb")  # noqa: SIM115 -- the daemon's stdout for its lifetime
        try:
            self._daemons[name] = subprocess.Popen(argv, stdout=out, stderr=subprocess.STDOUT, env=self.env, cwd=self.root)
        finally:
            out.close()

    def _start_daemons(self) -> None:
        root = self.root
        self._spawn(
            "munged",
            [
                program("munged"),
                "--foreground",
                "--force",  # the socket's parent folders (/tmp) need not pass munged's permission audit
                f"--socket={root / 'munge.sock'}",
                f"--key-file={root / 'munge.key'}",
                f"--pid-file={root / 'munged.pid'}",
                f"--log-file={root / 'log' / 'munged.log'}",
                f"--seed-file={root / 'munged.seed'}",
            ],
        )
        self._wait_for(lambda: (root / "munge.sock").exists(), "munged did not create its socket")
        self._spawn("slurmctld", [program("slurmctld"), "-D"])
        self._spawn("slurmd", [program("slurmd"), "-D", "-N", self.node])

    def _wait_for(self, ready, what: str, timeout: float = START_S) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            dead = [name for name, p in self._daemons.items() if p.poll() is not None]
            if dead:
                raise SlurmUnavailable(f"{', '.join(dead)} exited at start-up; {self.logs()}")
            if ready():
                return
            time.sleep(0.2)
        raise SlurmUnavailable(f"{what} within {timeout:.0f} s; {self.logs()}")

    def _wait_idle(self) -> None:
        def idle() -> bool:
            out = self.command(["sinfo", "-h", "-N", "-n", self.node, "-o", "%T"], check=False)
            return out.strip() == "idle"

        self._wait_for(idle, f"node {self.node} was not idle in sinfo")

    # ------------------------------------------------------------------ use
    def command(self, argv: list[str], *, check: bool = True, timeout: float = 30.0) -> str:
        """Run a Slurm client command against this cluster; its stdout (stderr too when it fails and
        ``check`` is False)."""
        proc = subprocess.run(
            [program(argv[0]) or argv[0], *argv[1:]], check=False, env=self.env, capture_output=True, text=True, timeout=timeout
        )
        if check and proc.returncode != 0:
            raise RuntimeError(f"{' '.join(argv)} failed ({proc.returncode}): {proc.stderr.strip()}")
        return proc.stdout if proc.returncode == 0 else proc.stdout + proc.stderr

    def job(self, job_id: str) -> dict[str, str]:
        """``scontrol show job <id>`` as a dict of its ``Key=Value`` fields."""
        out = self.command(["scontrol", "show", "job", "-o", str(job_id)])
        fields = {}
        for item in out.split():
            key, sep, value = item.partition("=")
            if sep:
                fields[key] = value
        return fields

    def queue(self) -> list[str]:
        """The ids of the jobs in the queue (pending or running)."""
        return self.command(["squeue", "-h", "-o", "%i"]).split()

    def wait_empty(self, timeout: float = STOP_S) -> list[str]:
        """Wait until the queue is empty (cancelled jobs leave it once their processes have ended);
        returns the ids still in it after ``timeout`` seconds."""
        deadline = time.monotonic() + timeout
        while (ids := self.queue()) and time.monotonic() < deadline:
            time.sleep(0.2)
        return ids

    def logs(self) -> str:
        """The tails of the daemons' logs (for a skip or failure message)."""
        if self.root is None:
            return "(no logs)"
        log = self.root / "log"
        names = ["slurmctld.out", "slurmctld.log", "slurmd.out", "slurmd.log", "munged.out", "munged.log"]
        return "; ".join(_tail(log / n) for n in names if (log / n).exists())

    # ------------------------------------------------------------------ stop
    def _processes(self) -> dict[int, str]:
        """Processes (not this one) whose environment names this cluster's folder: its daemons,
        ``slurmstepd`` and the jobs' processes (sbatch exports ``SLURM_CONF``). pid -> command line."""
        found = {}
        marker = str(self.root).encode()
        for entry in Path("/proc").iterdir():
            if not entry.name.isdigit() or int(entry.name) == os.getpid():
                continue
            try:
                if marker in (entry / "environ").read_bytes():
                    found[int(entry.name)] = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:  # gone, or not ours to read
                continue
        return found

    def stop(self) -> list[str]:
        """Cancel every job, stop the daemons, kill what is left; returns the command lines of the
        processes that were still alive after the daemons stopped and had to be killed
        (``survivors``: those still alive after that, which should never be any)."""
        if self.root is None:
            return []
        if self._daemons.get("slurmctld") and self._daemons["slurmctld"].poll() is None:
            self.command(["scancel", "--full", "--user", self.user], check=False)
            with contextlib.suppress(RuntimeError, subprocess.TimeoutExpired):  # a controller that no longer answers
                self.wait_empty()
        for name in ("slurmd", "slurmctld", "munged"):
            proc = self._daemons.get(name)
            if proc is None or proc.poll() is not None:
                continue
            proc.terminate()
            try:
                proc.wait(STOP_S / 2)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(STOP_S / 2)
        left = self._processes()
        for pid in left:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        deadline = time.monotonic() + STOP_S / 2
        while (survivors := self._processes()) and time.monotonic() < deadline:
            time.sleep(0.1)
        self.survivors = sorted(survivors.values())
        shutil.rmtree(self.root, ignore_errors=True)
        self.root = None
        self._daemons.clear()
        return sorted(left.values())


def start_or_skip(**kwargs) -> SlurmCluster:
    """A started :class:`SlurmCluster`, or ``pytest.skip`` with the reason it cannot start here."""
    import pytest

    try:
        return SlurmCluster(**kwargs).start()
    except SlurmUnavailable as exc:
        pytest.skip(f"no local Slurm cluster: {exc}")
