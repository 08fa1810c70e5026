"""Kill-safe outputs: `kill -9` of `vascfem mesh` while it writes leaves the old file (or the complete
new one) at the path and a recognisable temporary file that the next run removes; in `vascfem
batch` a worker killed by SIGKILL fails its case alone, and a rerun redoes only that case."""

import os
import signal
import subprocess
import sys
import threading
import time

import exporters
from vascfem.app.batch import run_batch

MESH = ["--rel", "0.6", "--boundary-layer", "1"]


def _temporaries(folder):
    return sorted(p.name for p in folder.iterdir() if ".vascfem-" in p.name)


def test_kill_during_the_write_leaves_the_old_file_and_the_next_run_cleans_up(tmp_path, data_dir):
    target = tmp_path / "out.msh"
    target.write_bytes(b"the previous complete mesh")
    command = [sys.executable, "-m", "vascfem.app.cli", "mesh", str(data_dir / "abdominal_aorta.stl"),
               "-o", str(target), "--json", *MESH]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        while proc.poll() is None and not any(t.endswith(".msh") for t in _temporaries(tmp_path)):
            time.sleep(0.0005)
        assert proc.poll() is None, "the run ended before its write could be caught"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    assert proc.returncode == -signal.SIGKILL
    (stray,) = [t for t in _temporaries(tmp_path) if t.endswith(".msh")]
    assert stray.startswith(f".out.vascfem-{proc.pid}-")
    assert target.read_bytes() == b"the previous complete mesh"

    done = subprocess.run(command, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert _temporaries(tmp_path) == []
    assert sum(len(b.data) for b in exporters.read(target).cells) > 0


def _kill_the_worker_of(name, stop):
    """SIGKILL the Dask worker whose child process writes `name` (once), return its pid."""
    while not stop.is_set():
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                cmdline = open(f"/proc/{pid}/cmdline", "rb").read().split(b"\0")
                parent = int(open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            if b"vascfem.app.cli" in cmdline and any(name.encode() in a for a in cmdline):
                time.sleep(0.5)
                os.kill(parent, signal.SIGKILL)
                return parent
        time.sleep(0.05)


def test_batch_worker_killed_fails_its_case_alone_and_rerun_redoes_it(tmp_path, data_dir):
    victim = data_dir / "ica_tube.stl"
    cases = tmp_path / "cases.toml"
    cases.write_text('[defaults]\nrel = 0.6\nboundary_layer = 1\n'
                     f'[[case]]\nname = "aorta"\nsurface = "{data_dir / "abdominal_aorta.stl"}"\n'
                     f'[[case]]\nname = "victim"\nsurface = "{victim}"\n')
    out = tmp_path / "out"
    stop = threading.Event()
    killer = threading.Thread(target=_kill_the_worker_of, args=("victim.msh", stop), daemon=True)
    killer.start()
    try:
        statuses = {s["name"]: s for s in run_batch(cases, out, workers=2)}
    finally:
        stop.set()
        killer.join()
    assert statuses["aorta"]["status"] == "ok" and (out / "aorta.msh").is_file()
    assert statuses["victim"]["status"] == "failed" and "worker" in statuses["victim"]["message"]
    assert not (out / "victim.msh").exists()

    again = {s["name"]: s for s in run_batch(cases, out, workers=1)}
    assert again["aorta"]["skipped"] and not again["victim"]["skipped"]
    assert again["victim"]["status"] == "ok" and (out / "victim.msh").is_file()
