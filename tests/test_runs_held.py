"""Runs held and contained (issue 18): an exclusive lock on a study's output folder and on a
person's session (a second start says who holds it; a killed holder leaves no stale lock),
worker processes that die with their parent, checkpoints written owner-only and whole, a local
Ray cluster that listens on 127.0.0.1 alone with token authentication, and a Ray task's returned
file names kept inside its group's folder."""
import ipaddress
import json
import os
import signal
import stat
import subprocess
import sys
import textwrap
import time

import pytest

from sim.files import Lock, Locked, write_atomic

# a local Ray cluster: never two at once on one machine (test workers share this file's group, conftest)
pytestmark = pytest.mark.xdist_group("ray")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _python(code, **env):
    """A Python process running ``code`` with this checkout's packages; it prints a line when ready."""
    full = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH")])), **env)
    proc = subprocess.Popen([sys.executable, "-c", textwrap.dedent(code)], cwd=ROOT, env=full, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    line = proc.stdout.readline()
    assert line, proc.stderr.read()
    return proc, line.strip()


def _kill(proc):
    proc.send_signal(signal.SIGKILL)
    proc.wait()


def test_a_second_start_says_who_holds_the_study_folder(tmp_path, capsys):
    from studies.ten_users.cli import main

    out = tmp_path / "study"
    holder, _ = _python(f"""
        import time
        from sim.files import Lock
        Lock({str(out / '.lock')!r}, "the study").acquire()
        print("held", flush=True)
        time.sleep(600)
        """)
    try:
        with pytest.raises(SystemExit) as exc:
            main(["--users", "Ada", "--numerals", "1", "--seeds", "0", "--samples", "32", "--efficiency-users", "0",
                  "--out", str(out)])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.count("\n") == 1
        assert f"the study folder {out} is in use by the study, pid {holder.pid} on " in err
        assert not (out / "study.json").exists() and not (out / "comparisons.sqlite").exists()
    finally:
        _kill(holder)
    with Lock(out / ".lock", "the next study"):  # the killed holder left no stale lock
        pass


def test_a_persons_session_is_held_by_one_process(tmp_path, capsys):
    from hitl.ask import main, session_locks
    from hitl.runs import RunSpec

    log = tmp_path / "ada.sqlite"
    run_lock = session_locks(RunSpec.of("Ada", 3, 0), log, tmp_path / "ada", replay=False)[1].path
    holder, _ = _python(f"""
        import time
        from sim.files import Lock
        Lock({str(run_lock)!r}, "Ada's session of numeral 3").acquire()
        print("held", flush=True)
        time.sleep(600)
        """)
    try:  # another checkpoint folder, the same person's run in the same log
        with pytest.raises(SystemExit) as exc:
            main(["--user", "Ada", "--numeral", "3", "--log", str(log), "--out", str(tmp_path / "elsewhere"),
                  "--T", "6", "--H", "2", "--S", "2", "--K", "2", "--N", "16"])
        err = capsys.readouterr().err
        assert exc.value.code == 2 and err.count("\n") == 1
        assert f"Ada's numeral 3 in {log} is in use by Ada's session of numeral 3, pid {holder.pid}" in err
        assert not log.exists()  # nothing was asked or written
    finally:
        _kill(holder)


def test_locks_conflict_between_open_files_and_free_on_release(tmp_path):
    first = Lock(tmp_path / "x" / ".lock", "the first").acquire()
    assert stat.S_IMODE((tmp_path / "x").stat().st_mode) == 0o700
    with pytest.raises(Locked, match=f"is in use by the first, pid {os.getpid()}"):
        Lock(tmp_path / "x" / ".lock", "the second").acquire()
    first.release()
    Lock(tmp_path / "x" / ".lock", "the second").acquire().release()


@pytest.mark.slow
def test_workers_die_with_their_parent(tmp_path):
    """A study's worker processes (busy in a job) are killed by the kernel when the study is."""
    parent, line = _python("""
        import os, time
        from concurrent.futures import ProcessPoolExecutor
        from multiprocessing import get_context
        from studies.ten_users.train import die_with_parent
        if __name__ == "__main__":
            pool = ProcessPoolExecutor(2, mp_context=get_context("spawn"), initializer=die_with_parent,
                                       initargs=(os.getpid(),))
            up = set()
            while len(up) < 2:  # both workers have run their initializer and taken a job
                up |= {f.result() for f in [pool.submit(os.getpid) for _ in range(4)]}
            jobs = [pool.submit(time.sleep, 600) for _ in range(2)]  # busy: they would not notice a dead parent
            time.sleep(2)
            print(" ".join(map(str, up)), flush=True)
            time.sleep(600)
        """)
    workers = [int(p) for p in line.split()]
    assert len(workers) == 2 and all(os.path.exists(f"/proc/{p}") for p in workers)
    _kill(parent)
    deadline = time.monotonic() + 60
    alive = workers
    while alive and time.monotonic() < deadline:
        alive = [p for p in workers if _alive(p)]
        time.sleep(0.1)
    assert not alive, f"workers outlived their parent: {alive}"


def _alive(pid) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_checkpoints_are_owner_only_and_whole(tmp_path, monkeypatch):
    from hitl.config import HitlConfig
    from hitl.runs import RunSpec
    from hitl.train import Algorithm2

    algo = Algorithm2([RunSpec.of("", 3, 0)], {}, HitlConfig(T=4, H=2, S=2, K=2, N=16, d_batch=8),
                      out_dir=tmp_path / "run")
    algo.train()
    ckpt = tmp_path / "run" / "checkpoint.pt"
    assert stat.S_IMODE(ckpt.stat().st_mode) == 0o600 and stat.S_IMODE(ckpt.parent.stat().st_mode) == 0o700
    before = ckpt.read_bytes()

    def full(fd):  # the disk fills while the checkpoint is flushed
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "fsync", full)
    with pytest.raises(OSError) as err:
        algo.save_checkpoint(ckpt)
    monkeypatch.undo()
    assert err.value.filename == str(ckpt) and err.value.errno == 28
    assert ckpt.read_bytes() == before and sorted(p.name for p in ckpt.parent.iterdir()) == ["checkpoint.pt"]
    algo.close()


def test_write_atomic_names_the_file_and_leaves_nothing_on_failure(tmp_path):
    target = tmp_path / "result.json"
    write_atomic(target, b"old")
    with pytest.raises(TypeError):
        write_atomic(target, "not bytes")  # any failure: the old file stays, no temp file
    assert target.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["result.json"]


# -- Ray ----------------------------------------------------------------------------------------------
LISTENING = """
    import ipaddress, json, os
    from hitl.distributed import connect, disconnect

    def tree(root):
        kids, pids = {}, {root}
        for p in filter(str.isdigit, os.listdir("/proc")):
            try:
                ppid = int(open(f"/proc/{p}/stat").read().rsplit(")", 1)[1].split()[1])
            except OSError:
                continue
            kids.setdefault(ppid, []).append(int(p))
        todo = [root]
        while todo:
            for k in kids.get(todo.pop(), []):
                pids.add(k)
                todo.append(k)
        return pids

    def listening(pids):
        inodes = set()
        for p in pids:
            try:
                for fd in os.listdir(f"/proc/{p}/fd"):
                    link = os.readlink(f"/proc/{p}/fd/{fd}")
                    if link.startswith("socket:["):
                        inodes.add(link[8:-1])
            except OSError:
                pass
        found = []
        for table in ("tcp", "tcp6"):
            for row in open(f"/proc/net/{table}").read().splitlines()[1:]:
                f = row.split()
                if f[3] == "0A" and f[9] in inodes:  # LISTEN
                    raw = bytes.fromhex(f[1].split(":")[0])
                    raw = b"".join(raw[i:i + 4][::-1] for i in range(0, len(raw), 4))
                    ip = ipaddress.ip_address(raw)
                    found.append(str(ip.ipv4_mapped or ip) if ip.version == 6 else str(ip))
        return found

    assert connect("local")
    import ray
    from ray._raylet import AuthenticationMode, get_authentication_mode
    mode = get_authentication_mode() == AuthenticationMode.TOKEN
    print(json.dumps({"listening": listening(tree(os.getpid())), "token": mode,
                      "gcs": ray.get_runtime_context().gcs_address}), flush=True)
    disconnect()
    print(json.dumps({"token_left": os.environ.get("RAY_AUTH_TOKEN")}), flush=True)
    """


@pytest.mark.slow
def test_a_local_ray_cluster_listens_on_127_0_0_1_alone_with_token_auth(tmp_path):
    pytest.importorskip("ray")
    proc, line = _python(LISTENING, HOME=str(tmp_path), RAY_AUTH_MODE="disabled")
    try:
        seen = json.loads(line)
        rest = json.loads(proc.stdout.readline())
        assert proc.wait(120) == 0, proc.stderr.read()[-2000:]
    finally:
        if proc.poll() is None:
            _kill(proc)
    assert len(seen["listening"]) >= 3, seen  # the GCS, the raylet, the driver's core worker at least
    assert all(ipaddress.ip_address(a).is_loopback for a in seen["listening"]), seen
    assert seen["gcs"].startswith("127.0.0.1:") and seen["token"]  # even with RAY_AUTH_MODE=disabled set
    assert not (tmp_path / ".ray").exists()  # the token lived in the environment only
    assert rest == {"token_left": None}


def test_a_ray_tasks_returned_names_stay_inside_its_group_folder(tmp_path):
    from hitl.config import HitlConfig
    from studies.scale_out import UntrustedResult, _receive, inside
    from studies.ten_users.plan import GroupJob

    gdir = tmp_path / "work" / "group0"
    job = GroupJob(dir=str(gdir), specs=(), hitl=HitlConfig(), log=str(tmp_path / "comparisons.sqlite"))
    for name in ("/x", "../x", "../../etc/passwd", ".lock", "a/b", "", "x\n", 3):
        with pytest.raises(UntrustedResult, match="refused"):
            inside(gdir, name)
        with pytest.raises(UntrustedResult):
            _receive(job, {"files": {name: b"evil", "result.json": b"{}"}, "log": b"", "where": {}})
    (tmp_path / "work" / "elsewhere").mkdir()
    os.symlink(tmp_path / "work" / "elsewhere" / "f", gdir / "link")
    with pytest.raises(UntrustedResult, match="leads outside"):
        inside(gdir, "link")
    with pytest.raises(UntrustedResult, match="other than files"):
        _receive(job, {"files": {"result.json": "not bytes"}, "log": b""})
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["elsewhere", "group0", "link", "work"]
    assert inside(gdir, "checkpoint.pt") == gdir / "checkpoint.pt"
