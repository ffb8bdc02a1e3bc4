"""What the control-path benchmark scripts share: one `guidance run` or
`guidance bench` and the figures taken from its report, and the loads run
beside them."""

import json
import os
import signal
import subprocess
import sys
import time

def run_guidance(binary, extra, report):
    """One `guidance run` with `extra` arguments, to the end; its figures."""
    subprocess.run(
        [str(binary), "run", "--quiet", "--report", str(report), *extra],
        check=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    return figures(report)


def figures(report):
    """The control path's percentiles, the samples' account, convergence
    and the CPU per message of a `guidance run` report."""
    r = json.loads(report.read_text())
    lat = r["latency"]
    path = lat["acquired_to_setpoint"]
    samples = r.get("samples", {})
    out = {
        "p50_us": path["p50_ns"] / 1e3,
        "p99_us": path["p99_ns"] / 1e3,
        "p999_us": path.get("p999_ns", 0) / 1e3,
        "published": samples.get("published", 0),
        "superseded": samples.get("superseded", 0),
        "lost": samples.get("lost", 0),
        "converged": all(t.get("converged") for t in r.get("targets", []) if t.get("reachable")),
        "path_count": path.get("count", 0),
        # Each process's CPU over the marker samples published (the bridges' too).
        "cpu_per_sample_us": {k: v / 1e3 for k, v in r.get("cpu_ns_per_sample", {}).items()},
        "markers_to_pose_us": lat["markers_to_pose"]["p50_ns"] / 1e3,
        "pose_to_setpoint_us": lat["pose_to_setpoint"]["p50_ns"] / 1e3,
        "setpoint_to_plant_us": lat["setpoint_to_plant"]["p50_ns"] / 1e3,
    }
    per_message = r.get("cpu_ns_per_message")
    if per_message:
        out["cpu_reg_us"] = per_message["registration"] / 1e3
        out["cpu_ctl_us"] = per_message["controller"] / 1e3
        out["cpu_feed_plant_us"] = per_message.get("tracker-feed plant", 0) / 1e3
        out["cpu_feed_publish_us"] = per_message.get("tracker-feed publishing", 0) / 1e3
    else:
        # Older builds: CPU per marker sample; the controller's over poses
        # and encoder readings it took.
        per_sample = r["cpu_ns_per_sample"]
        samples = r["samples"]["published"] if "samples" in r else None
        out["cpu_reg_us"] = per_sample["registration"] / 1e3
        ctl = per_sample["controller"]
        def taken(c):
            return c["processed"] + c["superseded"] + sum(c["rejected"].values())

        poses = taken(r["poses"])
        readings = taken(r["encoders"]["consumed"]) if r.get("encoders") else 0
        if samples:
            ctl = ctl * samples / max(1, poses + readings)
        out["cpu_ctl_us"] = ctl / 1e3
    return out


def run_bench(binary, out, cpu=None, search=False):
    """`guidance bench` over iceoryx2, blocking, at 500 Hz for 2 s: the
    floor (its round trip), its pipeline, and with `search` the sustained
    rate."""
    pin = ["taskset", "-c", str(cpu)] if cpu is not None else []
    proc = subprocess.run(
        [
            *pin,
            str(binary),
            "bench",
            "--rate",
            "500",
            "--duration",
            "2",
            "--transports",
            "iceoryx2",
            "--wait",
            "block",
            *([] if search else ["--no-search"]),
            "--quiet",
            "--json",
            "--out",
            str(out),
        ],
        check=True,
        capture_output=True,
        text=True,
    )
    j = json.loads(proc.stdout)
    floor = next(f for f in j["floor"] if f["transport"] == "iceoryx2" and f["wait"] == "block")
    pipeline = next(r for r in j["runs"] if r["transport"] == "iceoryx2")
    result = {
        "floor_p50_us": floor["p50_ns"] / 1e3,
        "floor_p99_us": floor["p99_ns"] / 1e3,
        "pipeline_p50_us": pipeline["hops"]["acquired_to_setpoint"]["p50_ns"] / 1e3,
        "pipeline_cpu_reg_us": pipeline["cpu_ns_per_sample"]["registration"] / 1e3,
        "pipeline_cpu_ctl_us": pipeline["cpu_ns_per_sample"]["controller"] / 1e3,
    }
    if search:
        result["sustained_hz"] = j["sustained_hz"]["iceoryx2"]
    return result


def cores():
    return len(os.sched_getaffinity(0))


MIXED_LOOP = r"""
d=$(mktemp -d); trap 'rm -rf "$d"' EXIT
printf '%s\n' '#include <math.h>' > "$d/work.c"
for i in $(seq 400); do echo "double f$i(double x) { return sin(x * $i) + cos(x / ($i + 1.0)); }" >> "$d/work.c"; done
while true; do
  dd if=/dev/zero of="$d/blob" bs=1M count=64 conv=fsync status=none
  cat "$d/blob" > /dev/null
  gcc -O2 -c "$d/work.c" -o "$d/work.o"
done
"""


class Load:
    """A load beside the runs (`quiet`, `busy`, `mixed`), ended with its
    process groups however the round ends."""

    def __init__(self, name):
        self.name = name
        self.procs = []

    def __enter__(self):
        if self.name not in ("quiet", "busy", "mixed"):
            raise SystemExit(f"--loads: unknown load {self.name!r} (quiet, busy, mixed)")
        for _ in range(cores() if self.name != "quiet" else 0):
            argv = ([sys.executable, "-c", "while True: pass"] if self.name == "busy"
                    else ["bash", "-c", MIXED_LOOP])
            self.procs.append(subprocess.Popen(argv, start_new_session=True,
                                               stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        return self

    def __exit__(self, *exc):
        for p in self.procs:
            try:
                os.killpg(p.pid, signal.SIGTERM)
            except ProcessLookupError:
                pass
        for p in self.procs:
            p.wait()
        return False


def wait_for(paths, run, limit_s=120):
    """Waits until every one of `paths` exists (a run's ready files); ends
    the script if `run` ends first or `limit_s` passes."""
    start = time.monotonic()
    while not all(p.exists() for p in paths):
        if run.poll() is not None:
            raise SystemExit(f"guidance run ended before {[str(p) for p in paths]}")
        if time.monotonic() - start > limit_s:
            raise SystemExit(f"no {[str(p) for p in paths]} after {limit_s} s")
        time.sleep(0.01)
