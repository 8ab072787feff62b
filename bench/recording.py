"""Does a recorded run keep every sample? (prints numbers)

    .venv/bin/python bench/recording.py [--minutes 10] [--period-s 0.001]

Starts the real `ufmd run` on the simulated rig in real time (1 kHz by default, a sine
reference keeping the arm moving, its bus on a free loopback port, a state directory of its
own), records a run with `ufmd cmd record start` and `stop` over Zenoh for `--minutes`, and
prints what the run's metadata counts: samples kept, samples lost (cycles the telemetry ring
overwrote before the main thread drained them), against the cycles the loop ran meanwhile (the
grid cycles between the two requests, less the periods it skipped).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from ufmd.bus_config import free_loopback_endpoint  # noqa: E402
from ufmd.client import Client, ClientError  # noqa: E402
from ufmd.run_files import Run, list_runs  # noqa: E402

RUN_WRITTEN_S = 120.0  # how long the run's files may take to appear after the stop


def wait_running(client_endpoint: str, daemon: subprocess.Popen, deadline_s: float = 60.0) -> None:
    end = time.monotonic() + deadline_s
    while time.monotonic() < end:
        if daemon.poll() is not None:
            raise RuntimeError(f"the daemon exited with status {daemon.returncode}")
        try:
            with Client(connect=(client_endpoint,), timeout_s=1.0) as client:
                if client.status()["state"] == "RUNNING":
                    return
        except ClientError:
            pass
        time.sleep(0.2)
    raise RuntimeError(f"the daemon did not run within {deadline_s} s")


def written_run(state_dir: Path) -> Run:
    """The run once its folder is whole (the stop's reply may have come first, in doubt)."""
    end = time.monotonic() + RUN_WRITTEN_S
    while time.monotonic() < end:
        complete = [run for run in list_runs(state_dir) if run.complete]
        if complete:
            return complete[-1]
        time.sleep(0.2)
    raise RuntimeError(f"no complete run in {state_dir} within {RUN_WRITTEN_S:g} s of the stop")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=10.0)
    parser.add_argument("--period-s", type=float, default=0.001)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="ufmd-recording-") as tmp:
        endpoint = free_loopback_endpoint()
        state_dir = Path(tmp) / "state"
        config = Path(tmp) / "ufmd.toml"
        config.write_text(f'[daemon]\nautostart = true\nstate_dir = "{state_dir}"\n[bus]\nlisten = ["{endpoint}"]\n'
                          f'[loop]\nperiod_s = {args.period_s}\n'
                          '[reference]\nkind = "sine"\namplitude_rad = 0.3\nfrequency_hz = 0.2\n')
        log = open(Path(tmp) / "daemon.log", "w")
        daemon = subprocess.Popen([sys.executable, "-m", "ufmd", "run", "--sim", "--config", str(config)],
                                  stdout=log, stderr=subprocess.STDOUT, cwd=REPO)
        try:
            wait_running(endpoint, daemon)
            with Client(connect=(endpoint,), timeout_s=30.0) as client:
                before = client.status()["loop"]
                started = client.command("record", {"action": "start", "label": "bench/recording.py"})
                assert started["ok"], started
                time.sleep(args.minutes * 60.0)
                asked_s = time.monotonic()
                stopped = client.command("record", {"action": "stop"})
                reply_s = time.monotonic() - asked_s
                meta = written_run(state_dir).meta
                after = client.status()["loop"]
                client.command("stop")
            daemon.wait(60)
        finally:
            if daemon.poll() is None:
                daemon.kill()
                daemon.wait()
            log.close()
        grid = round((meta["t_last_s"] - meta["t_first_s"]) / args.period_s) + 1
        skipped = after["missed_periods"] - before["missed_periods"]
        print(json.dumps({
            "period_s": args.period_s, "minutes": args.minutes, "samples": meta["samples"], "lost": meta["lost"],
            "grid_cycles_first_to_last_sample": grid, "periods_skipped_by_late_wakes": grid - meta["samples"] - meta["lost"],
            "missed_periods_meanwhile_by_the_status": skipped, "overruns_meanwhile": after["overruns"] - before["overruns"],
            "stop_reply_s": round(reply_s, 3), "stop_reply": stopped.get("detail") or stopped.get("reason"),
        }, indent=2))
        print(f"{meta['samples']} samples kept, {meta['lost']} lost; {grid} grid cycles from the first sample to the "
              f"last, {grid - meta['samples'] - meta['lost']} of them skipped by late wakes (the status counts "
              f"{skipped} missed periods meanwhile)")
        return 0 if meta["lost"] == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
