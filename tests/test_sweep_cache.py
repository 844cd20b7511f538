"""The sweep cache survives real use: atomic writes, bad cache files reported by name and
recomputed, a model-source hash in the key, and Ctrl-C that stops a parallel sweep (local
processes and Dask) within 2 s with status 130, keeping every finished result."""
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from chebyshade.model import preset
from chebyshade.model import sweep as sw

CFGS = sw.expand({"normal_frac": [10, 12]}, preset("default"))[0]


def _keep(r):
    return {k: v for k, v in r.items() if k not in ("eval_seconds", "cached")}


def _run(cache, log):
    return sw.run(CFGS, cache, n_triangles=5, workers=1, progress=False) if log is None else \
        sw._map_cached(sw._eval_job, [(c.to_dict(), 5, 1) for c in CFGS], _files(cache),
                       workers=1, progress=False, log=log.append)


def _files(cache):
    return [Path(cache) / f"{sw._cache_key({'cfg': c.to_dict(), 'n': 5, 'seed': 1})}.json"
            for c in CFGS]


@pytest.fixture(scope="module")
def fresh(tmp_path_factory):
    """One measured cache: its directory, its two files' text and the rows."""
    cache = tmp_path_factory.mktemp("cache")
    rows = _run(cache, None)
    assert [r["cached"] for r in rows] == [False, False]
    return cache, [f.read_text() for f in _files(cache)], rows


def _edited(text):
    doc = json.loads(text)
    doc["row"]["max_angle_deg"] = 0.0                 # a "better" result, checksum unchanged
    return json.dumps(doc)


def _foreign(text, other):
    return other                                      # the other configuration's entry


CORRUPTIONS = {
    "truncated": (lambda t, o: t[: len(t) // 2], "not valid JSON (truncated?)"),
    "empty": (lambda t, o: "", "empty"),
    "empty object": (lambda t, o: "{}", "not a chebyshade cache entry"),
    "old format (a bare row)": (lambda t, o: json.dumps(json.loads(t)["row"]),
                                "not a chebyshade cache entry"),
    "foreign": (_foreign, "foreign: it holds key"),
    "hand-edited": (lambda t, o: _edited(t), "checksum does not match"),
    "not UTF-8": (lambda t, o: b"\xff\xfe".decode("latin-1") + t, "unreadable (UnicodeDecodeError"),
}


@pytest.mark.parametrize("kind", sorted(CORRUPTIONS))
def test_a_bad_cache_file_is_named_and_recomputed(fresh, tmp_path, kind):
    cache0, texts, rows0 = fresh
    make, reason = CORRUPTIONS[kind]
    files = _files(tmp_path)
    files[1].write_text(texts[1])
    bad = make(texts[0], texts[1])
    files[0].write_bytes(bad.encode("latin-1") if kind == "not UTF-8" else bad.encode())
    log = []
    rows = _run(tmp_path, log)
    assert len(log) == 1 and str(files[0]) in log[0] and reason in log[0], log
    assert "recomputing" in log[0]
    assert [r["cached"] for r in rows] == [False, True]
    assert [_keep(r) for r in rows] == [_keep(r) for r in rows0]        # the same measurement
    assert sw._read_cached(files[0]) == (_keep(rows0[0]) | {"eval_seconds": rows[0]["eval_seconds"]},
                                         None)
    log.clear()
    assert [r["cached"] for r in _run(tmp_path, log)] == [True, True] and log == []


def test_a_failed_write_leaves_the_previous_file_and_no_temporary(tmp_path):
    f = tmp_path / "abc.json"
    sw._write_cached(f, {"a": 1})
    before = f.read_text()
    with pytest.raises(TypeError):
        sw._write_cached(f, {"a": object()})         # fails half-way through json.dump
    assert f.read_text() == before and sw._read_cached(f) == ({"a": 1}, None)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["abc.json"]


def test_a_model_change_recomputes(fresh, tmp_path, monkeypatch):
    cache, _, _ = fresh
    assert [r["cached"] for r in sw.run(CFGS, cache, n_triangles=5, workers=1,
                                        progress=False)] == [True, True]
    monkeypatch.setattr(sw, "model_source_hash", lambda: "0123456789abcdef")
    assert [r["cached"] for r in sw.run(CFGS, cache, n_triangles=5, workers=1,
                                        progress=False)] == [False, False]


def test_the_source_hash_follows_the_files(tmp_path):
    (tmp_path / "a.py").write_text("x = 1\n")
    (tmp_path / "b.py").write_text("y = 2\n")
    (tmp_path / "notes.txt").write_text("not a source")
    h0 = sw.sources_hash(tmp_path)
    (tmp_path / "notes.txt").write_text("still not a source")
    assert sw.sources_hash(tmp_path) == h0
    (tmp_path / "b.py").write_text("y = 3\n")
    h1 = sw.sources_hash(tmp_path)
    (tmp_path / "c.py").write_text("")
    assert len({h0, h1, sw.sources_hash(tmp_path)}) == 3
    model_dir = Path(sw.__file__).resolve().parent
    assert sw.model_source_hash() == sw.sources_hash(model_dir)
    assert (model_dir / "sweep.py").exists() and (model_dir / "fxp.py").exists()


# --- Ctrl-C ---------------------------------------------------------------------------------
def _terminal_sigint():
    """(``preexec_fn``) SIGINT's default disposition in the child, as under a terminal: a test
    run started as a background job of a non-interactive shell (``make test &``) inherits
    SIGINT *ignored*, and the child would never see the Ctrl-C the test sends."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _interrupt(cmd, cache: Path, cwd=None, first_timeout=240):
    """Start ``cmd``, wait for its first cache file, send SIGINT; returns
    ``(returncode, seconds from SIGINT to exit, stdout, stderr, time.monotonic() of the
    SIGINT)`` (the monotonic clock is the system's, the same in every process)."""
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=cwd,
                         preexec_fn=_terminal_sigint)
    t0 = time.monotonic()
    try:
        while not (cache.is_dir() and any(cache.glob("*.json"))):
            assert p.poll() is None, p.communicate()
            assert time.monotonic() - t0 < first_timeout, "no result in time"
            time.sleep(0.02)
        t1 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
        return p.returncode, time.monotonic() - t1, out, err, t1
    finally:
        if p.poll() is None:
            p.kill()


def test_ctrl_c_stops_a_parallel_sweep_within_2_s_keeping_finished_results(tmp_path, capsys):
    out = tmp_path / "sw"
    args = ["sweep", "-o", str(out), "--set", "normal_frac=10,12,14,16",
            "--set", "form=orthogonal,recurrence", "--no-baseline", "-n", "10",
            "--workers", "2"]
    rc, dt, so, se, _ = _interrupt([sys.executable, "-m", "chebyshade"] + args, out / "cache")
    assert rc == 130 and dt < 2.0, (rc, dt, se)
    assert "Traceback" not in se + so
    last = se.strip().splitlines()[-1]
    assert last.startswith("chebyshade sweep: interrupted: ") and "cached in" in last
    done = int(last.split("interrupted: ")[1].split(" of ")[0])
    files = sorted((out / "cache").glob("*.json"))
    assert done >= 1 and len(files) == done < 8
    assert all(sw._read_cached(f)[0] is not None for f in files)
    assert not list((out / "cache").glob("*.tmp"))
    # a re-run resumes: the finished rows come from the cache
    from chebyshade.gen.cli import main
    assert main(args[:-1] + ["1", "--max", str(done + 1)]) == 0
    assert f"{done + 1} configurations ({done} from cache)" in capsys.readouterr().out


DASK_SCRIPT = textwrap.dedent('''
    import sys
    import time
    from pathlib import Path

    def slow(x):
        import time
        time.sleep(0.3)
        return {"x": x}

    if __name__ == "__main__":
        import distributed
        from chebyshade.model.sweep import _map_cached
        cache = Path(sys.argv[1])
        cache.mkdir(parents=True, exist_ok=True)
        with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=True,
                                      protocol="tcp", scheduler_port=0, host="127.0.0.1",
                                      dashboard_address=None) as cluster:
            try:
                _map_cached(slow, list(range(40)), [cache / f"{k:04d}.json" for k in range(40)],
                            scheduler=cluster.scheduler_address, progress=False)
            except KeyboardInterrupt as e:
                print(f"{time.monotonic():.6f}", type(e).__name__, e, flush=True)
        sys.exit(130)
''')


@pytest.mark.slow
def test_ctrl_c_stops_a_dask_sweep_within_2_s(tmp_path):
    pytest.importorskip("distributed")
    script = tmp_path / "dask_sweep.py"
    script.write_text(DASK_SCRIPT)
    cache = tmp_path / "cache"
    rc, dt, so, se, t_int = _interrupt([sys.executable, str(script), str(cache)], cache)
    # the sweep gives up within 2 s (the script's own LocalCluster then takes its time to close)
    t_caught, kind, msg = so.split(" ", 2)
    assert rc == 130 and float(t_caught) - t_int < 2.0, (rc, dt, so, se)
    assert kind == "SweepInterrupted" and msg.startswith("interrupted: ") and "Traceback" not in se
    done = int(msg.split("interrupted: ")[1].split(" of ")[0])
    files = sorted(cache.glob("*.json"))
    assert 1 <= done == len(files) < 40
    assert [sw._read_cached(f)[0] for f in files] == [{"x": int(f.stem)} for f in files]


TOOL_SCRIPT = textwrap.dedent('''
    import subprocess
    import sys
    import time
    from pathlib import Path

    def job(k):
        """Job 0 finishes at once; the others run a long 'tool' (as a synthesis runs yosys)."""
        if k == 0:
            return {"k": 0}
        p = subprocess.Popen(["sleep", "60"])
        (Path(sys.argv[1]) / "pids" / str(p.pid)).write_text("")
        p.wait()
        return {"k": k}

    if __name__ == "__main__":
        from chebyshade.model.sweep import _map_cached
        d = Path(sys.argv[1])
        (d / "pids").mkdir(parents=True)
        (d / "cache").mkdir()
        try:
            _map_cached(job, list(range(6)), [d / "cache" / f"{k}.json" for k in range(6)],
                        workers=2, progress=False)
        except KeyboardInterrupt as e:
            print(type(e).__name__, e, flush=True)
            sys.exit(130)
''')


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (FileNotFoundError, ProcessLookupError):
        return False
    return state not in ("Z", "X")


@pytest.mark.skipif(not Path("/proc").is_dir() or os.name != "posix", reason="needs /proc")
def test_ctrl_c_also_stops_the_tools_running_jobs_started(tmp_path):
    script = tmp_path / "tools.py"
    script.write_text(TOOL_SCRIPT)
    p = subprocess.Popen([sys.executable, str(script), str(tmp_path / "w")],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         preexec_fn=_terminal_sigint)
    try:
        t0, piddir = time.monotonic(), tmp_path / "w" / "pids"
        while not (piddir.is_dir() and len(list(piddir.iterdir())) >= 2):   # both workers busy
            assert p.poll() is None and time.monotonic() - t0 < 120, p.communicate()
            time.sleep(0.02)
        pids = [int(f.name) for f in piddir.iterdir()]
        assert all(_alive(q) for q in pids)
        t1 = time.monotonic()
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=30)
        assert p.returncode == 130 and time.monotonic() - t1 < 2.0, (out, err)
    finally:
        if p.poll() is None:
            p.kill()
    assert out.startswith("SweepInterrupted interrupted: 1 of 6") and "Traceback" not in err
    deadline = time.monotonic() + 2.0
    while any(_alive(q) for q in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(q) for q in pids), "a job's tool outlived the interrupted sweep"
    assert sw._read_cached(tmp_path / "w" / "cache" / "0.json") == ({"k": 0}, None)
