"""What a killed recorder and a killed device cost, at the rig's real rate.

Recorder: ``pbdlab record`` records a demonstration played at speed 1 and is killed with
SIGKILL a few seconds in; ``pbdlab recover`` restores the file, and the loss is the time
between the last recovered sample and the kill. The baseline is the writer's flush interval
(0.5 s), the most a kill may take by design. Device: the force-torque process is killed and
started again in the same session; the gap in its stream is measured against the time it
was away (its liveliness lost and regained, as ``recording_stats`` names them).

A network cut (``--cut S``, repeatable, needs root): the sensors in one network namespace,
the recorder in another, the veth between them down for S seconds of a session played at
half speed; the force-torque samples lost against those published, and how soon after the
link the devices' liveliness was back.

    python -m bench.faults [--repeats 5] [--cut 5 --cut 15] [--json]
"""

from __future__ import annotations

import argparse
import json
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from mcap.reader import make_reader

from recorder.capture import Capture, CaptureConfig, recorders_filed
from recorder.recover import recover
from services.sensors.rig import DeviceNode, RigConfig, run_rig
from services.transport import TransportConfig, free_loopback_endpoint, open_session

SETUP, TRIAL, SEED = "b3c1", 2, 7
FLUSH_INTERVAL_S = CaptureConfig(out=Path("-")).flush_interval_s
REPO = Path(__file__).resolve().parents[1]


def _pbdlab(*args: str, **kw: object) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "services.cli", *args], cwd=REPO,
                            start_new_session=True, **kw)  # type: ignore[call-overload]


def recorder_kill_loss_s(folder: Path, after_s: float) -> float:
    """Seconds of samples lost when the recorder is killed ``after_s`` into a session."""
    endpoint = free_loopback_endpoint()
    out, fixed = folder / "killed.mcap", folder / "fixed.mcap"
    with open_session(TransportConfig(listen=(endpoint,))) as hub:
        rec = _pbdlab("record", "--out", str(out), "--connect", endpoint, "--quiet",
                      stderr=subprocess.DEVNULL)
        try:
            deadline = time.monotonic() + 60
            while not recorders_filed(hub):
                if time.monotonic() > deadline:
                    raise SystemExit("the recorder never came up")
                time.sleep(0.1)
            stop = threading.Event()
            rig = threading.Thread(target=run_rig, args=(hub, RigConfig(
                setup=SETUP, trial=TRIAL, seed=SEED, speed=1.0, rig="k",
                wait_subscribers_s=10)), kwargs={"stop": stop}, daemon=True)
            rig.start()
            time.sleep(after_s)
            killed_ns = time.time_ns()
            rec.send_signal(signal.SIGKILL)
            rec.wait()
            stop.set()
            rig.join(60)
        finally:
            if rec.poll() is None:
                rec.kill()
    recover(out, fixed)
    with open(fixed, "rb") as f:
        last_ns = max(m.log_time for _s, _c, m in make_reader(f).iter_messages())
    return (killed_ns - last_ns) / 1e9


def device_restart_gap(folder: Path, away_s: float) -> dict[str, float]:
    """The force-torque process killed and started again ``away_s`` later: seconds of its
    stream missing, against the liveliness outage the recorder noted."""
    endpoint = free_loopback_endpoint()
    rig_name = "d"
    with open_session(TransportConfig(listen=(endpoint,))) as hub:
        ft = _pbdlab("sensors", "ft", "--rig", rig_name, "--connect", endpoint,
                     "--sessions", "1", stderr=subprocess.DEVNULL)
        try:
            cap = Capture(hub, CaptureConfig(out=folder / "device.mcap"))
            cap.start()
            rig = threading.Thread(target=run_rig, args=(hub, RigConfig(
                setup=SETUP, trial=TRIAL, seed=SEED, speed=1.0, rig=rig_name,
                devices=("mocap", "tactile", "kinect"), external=("ft",),
                wait_subscribers_s=10, device_timeout_s=120)), daemon=True)
            rig.start()
            key = f"pbd/{rig_name}/ft/wrench"
            while not any(s.key == key and s.messages > 2000 for s in cap.status().streams):
                time.sleep(0.02)
            ft.send_signal(signal.SIGKILL)
            ft.wait()
            time.sleep(away_s)
            with open_session(TransportConfig(connect=(endpoint,))) as again:
                node = threading.Thread(target=DeviceNode(again, "ft", rig=rig_name).run,
                                        args=(1,), daemon=True)
                node.start()
                rig.join(300)
                node.join(60)
            cap.close()
        finally:
            if ft.poll() is None:
                ft.kill()
    return _gap(folder / "device.mcap", key)


def _recording_stats(path: Path) -> dict[str, Any]:
    with open(path, "rb") as f:
        meta = {m.name: dict(m.metadata) for m in make_reader(f).iter_metadata()}
    return {k: json.loads(v) for k, v in meta["recording_stats"].items()
            if k in ("streams", "sessions")}


def _gap(path: Path, key: str) -> dict[str, float]:
    """The longest missing span of ``key`` and its liveliness outage, as the recorder's
    ``recording_stats`` names them."""
    stream = next(s for s in _recording_stats(path)["streams"] if s["key"] == key)
    span = max(stream["missing_spans"], key=lambda s: s["last_missing"] - s["first_missing"])
    return {"gap_s": (span["before_unix_ns"] - span["after_unix_ns"]) / 1e9,
            "away_s": (span["liveliness_regained_unix_ns"]
                       - span["liveliness_lost_unix_ns"]) / 1e9,
            "samples_missing": span["last_missing"] - span["first_missing"] + 1}


def network_cut(folder: Path, cut_s: float) -> dict[str, float]:
    """Sensors on one host, the recorder on another (network namespaces), the link between
    them down for ``cut_s`` seconds of a session at half speed: what was lost, and how soon
    after the link the recorder had the devices back."""
    from bench.netns import netns_pair, unusable_reason

    why = unusable_reason()
    if why is not None:
        raise SystemExit(f"--cut needs network namespaces: {why}")
    out = folder / f"cut{cut_s:g}.mcap"
    cmd = [sys.executable, "-m", "services.cli"]
    with netns_pair() as net:
        endpoint = f"tcp/{net.addr_b}:7447"
        rec = net.popen(net.b, [*cmd, "record", "--out", str(out), "--listen", endpoint,
                                "--until-stop", "--quiet"], stderr=subprocess.DEVNULL,
                        cwd=REPO)
        rig = net.popen(net.a, [*cmd, "sensors", "rig", "--setup", SETUP, "--trial",
                                str(TRIAL), "--seed", str(SEED), "--speed", "0.5", "--rig",
                                "cut", "--connect", endpoint, "--wait-subscribers", "60"],
                        stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, cwd=REPO)
        assert rig.stderr is not None
        for line in rig.stderr:
            if b"started" in line:
                break
        time.sleep(6.0)
        net.cut()
        time.sleep(cut_s)
        net.restore()
        restored_ns = time.time_ns()
        rig.communicate(timeout=300)
        rec.wait(timeout=300)
    stats = _recording_stats(out)
    (session,) = stats["sessions"]
    key = "pbd/cut/ft/wrench"
    published = session.get("published", {}).get(key, 0)
    stream = next(s for s in stats["streams"] if s["key"] == key)
    spans = [s for s in stream["missing_spans"] if s.get("liveliness_regained_unix_ns")]
    back = (spans[0]["liveliness_regained_unix_ns"] - restored_ns) / 1e9 if spans else 0.0
    return {"cut_s": cut_s, "ft_published": published,
            "ft_lost": published - stream["messages"],
            "back_after_link_s": back, "stopped": bool(session.get("stopped"))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=5, help="kills of each kind (default 5)")
    ap.add_argument("--cut", type=float, action="append", default=None, metavar="S",
                    help="also cut the link between two network namespaces for S seconds "
                         "(repeatable; needs root)")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = ap.parse_args(argv)
    losses, gaps = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            folder = Path(tmp) / str(i)
            folder.mkdir()
            losses.append(recorder_kill_loss_s(folder, 2.0 + 0.37 * i))
            gaps.append(device_restart_gap(folder, 1.0))
            print(f"  kill {i + 1}/{args.repeats}: recorder lost {losses[-1]:.3f} s; device "
                  f"gap {gaps[-1]['gap_s']:.2f} s for {gaps[-1]['away_s']:.2f} s away",
                  file=sys.stderr)
        cuts = [network_cut(Path(tmp), c) for c in args.cut or ()]
    loss = ({"median": statistics.median(losses), "max": max(losses),
             "flush_interval_s": FLUSH_INTERVAL_S} if losses else {})
    dev = ({"median_gap_s": statistics.median(g["gap_s"] for g in gaps),
            "median_away_s": statistics.median(g["away_s"] for g in gaps)} if gaps else {})
    if args.json:
        print(json.dumps({"recorder_kill_loss_s": loss, "device_restart": dev,
                          "network_cuts": cuts}, indent=2))
        return 0
    if loss:
        print(f"recorder SIGKILL at speed 1: lost median {loss['median']:.3f} s, max "
              f"{loss['max']:.3f} s (flush interval {FLUSH_INTERVAL_S} s: ratio "
              f"{loss['max'] / FLUSH_INTERVAL_S:.2f})")
    if dev:
        print(f"ft process SIGKILL + restart: stream gap median {dev['median_gap_s']:.2f} s "
              f"for {dev['median_away_s']:.2f} s without liveliness (ratio "
              f"{dev['median_gap_s'] / dev['median_away_s']:.2f})")
    for c in cuts:
        print(f"link cut {c['cut_s']:g} s: {c['ft_lost']:.0f} of {c['ft_published']:.0f} ft "
              f"samples lost ({c['ft_lost'] / c['ft_published']:.1%}); devices back "
              f"{c['back_after_link_s']:.1f} s after the link; session "
              f"{'stopped' if c['stopped'] else 'never stopped'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
