"""``scout-agent``: one scout's estimators and publisher, fed by Zenoh proprio frames or a log file.

``main()`` only parses arguments into :class:`~agent.settings.AgentSettings`; :func:`run` is the typed
program (testable in-process). SIGINT/SIGTERM end the input loop after the current batch and start the
graceful flush; a second signal cuts the flush short. Exit codes: 0 done (also when the flush timed
out: what is missing is logged and kept on disk), 1 an input file or state dir that cannot be used,
2 bad settings.
"""

from __future__ import annotations

import argparse
import logging
import queue
import signal
import sys
import threading
import time
from collections.abc import Sequence
from pathlib import Path
from types import FrameType

from agent.errors import AgentError, SettingsError
from agent.settings import AgentSettings, load_settings
from schemas import codec
from schemas.codec import WireError
from schemas.messages import ProprioFrames
from schemas.settings_cli import Flag, add_settings_arguments, overrides_from_args

log = logging.getLogger("scout-agent")


class StopFlag:
    """Set by the first SIGINT/SIGTERM (stop the input), ``abort`` by the second (skip the flush wait)."""

    def __init__(self) -> None:
        self.stop = threading.Event()
        self.abort = threading.Event()

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        if self.stop.is_set():
            self.abort.set()
        self.stop.set()
        log.info("signal %d: %s", signum, "aborting the flush" if self.abort.is_set() else "stopping")

    def install(self) -> None:
        if threading.current_thread() is threading.main_thread():
            signal.signal(signal.SIGINT, self)
            signal.signal(signal.SIGTERM, self)


class FrameReestimator:
    """``--estimate-state``: each batch's ``base_*`` from :class:`~agent.state_estimation.StateEstimator`
    before the node sees it (off: frames pass unchanged). A batch that is not this agent's passes
    unchanged, so the node rejects and counts it without disturbing the estimator; one the estimator
    cannot use is counted as rejected and dropped (its pose would not be the robot's own)."""

    def __init__(self, node: object, settings: AgentSettings) -> None:
        from agent.kinematics import RobotModel
        from agent.node import AgentNode
        from agent.state_estimation import StateEstimator

        assert isinstance(node, AgentNode)
        self.node = node
        self.estimator = StateEstimator(RobotModel.load(settings.robot)) if settings.estimate_state else None

    def __call__(self, frames: ProprioFrames) -> ProprioFrames | None:
        from agent.errors import FrameError
        from agent.state_estimation import EstimationError

        if self.estimator is None:
            return frames
        try:
            self.node.check_frames(frames)
        except FrameError:
            return frames
        try:
            return self.estimator.reestimate(frames)
        except EstimationError as err:
            self.node.counters["proprio_rejected"] += 1
            log.warning("proprio batch not re-estimated (dropped): %s", err)
            return None

    def feed(self, payload: bytes) -> None:
        """A raw Zenoh payload: decoded here when re-estimating (bad bytes go to the node, which counts them)."""
        if self.estimator is None:
            self.node.feed(payload)
            return
        try:
            frames = codec.decode_as(payload, ProprioFrames)
        except WireError:
            self.node.feed(payload)
            return
        estimated = self(frames)
        if estimated is not None:
            self.node.step(estimated)


def _replay(node: object, path: Path, settings: AgentSettings, stop: StopFlag) -> None:
    from agent.node import AgentNode
    from agent.proprio_log import LogStats, read_frames

    assert isinstance(node, AgentNode)
    reestimate = FrameReestimator(node, settings)
    stats = LogStats()
    wall0: float | None = None
    t0 = 0.0
    for frames in read_frames(path, stats):
        if stop.stop.is_set():
            break
        if settings.realtime:
            if wall0 is None:
                wall0, t0 = time.monotonic(), float(frames.t[0])
            target = wall0 + (float(frames.t[-1]) - t0)
            while not stop.stop.is_set() and (wait := target - time.monotonic()) > 0:
                node.tick()
                time.sleep(min(0.02, wait))
            if stop.stop.is_set():
                break
        estimated = reestimate(frames)
        if estimated is not None:
            node.step(estimated)
    log.info("replayed %d batches of %s (rejected %s, %d trailing bytes)", stats.records, path,
             stats.rejects or "none", stats.truncated_bytes)
    for reason, count in stats.rejects.items():
        node.counters[f"log_rejected_{reason}"] = count


def _listen(node: object, settings: AgentSettings, stop: StopFlag) -> None:
    from agent.node import AgentNode

    assert isinstance(node, AgentNode)
    reestimate = FrameReestimator(node, settings)
    inbox: queue.Queue[bytes] = queue.Queue(maxsize=settings.proprio_queue)
    node.subscribe_proprio(inbox)
    while not stop.stop.is_set():
        try:
            payload = inbox.get(timeout=0.05)
        except queue.Empty:
            node.tick()
            continue
        reestimate.feed(payload)


def run(settings: AgentSettings, stop: StopFlag | None = None) -> int:
    """The scout process: pipeline → node → (replay | Zenoh input) → graceful flush → ``--out``."""
    from agent.kinematics import RobotModel
    from agent.node import AgentNode
    from agent.pipeline import ScoutPipeline

    stop = stop or StopFlag()
    replay = settings.replay_path
    if replay is None and not settings.publish:
        raise SettingsError("--proprio zenoh needs Zenoh: give --proprio FILE with --no-publish")
    if replay is not None and not replay.is_file():
        raise SettingsError(f"--proprio {replay}: no such file")
    try:
        robot = RobotModel.load(settings.robot)
    except (FileNotFoundError, ValueError) as err:
        raise SettingsError(f"--robot {settings.robot}: {err}") from None
    config = settings.agent_config()
    pipeline = ScoutPipeline(robot, config)
    log.info("%s/%s epoch %d (%s) from %s", settings.mission, settings.agent, config.epoch, settings.robot,
             replay or "zenoh")
    with AgentNode(settings, pipeline) as node:
        if replay is not None:
            _replay(node, replay, settings, stop)
        else:
            _listen(node, settings, stop)
        missing = node.shutdown(abort=stop.abort)
        counters = node.status().counters
    if settings.out is not None:
        settings.out.mkdir(parents=True, exist_ok=True)
        pipeline.grid.save(settings.out / "grid.npz")
        log.info("local grid saved to %s", settings.out / "grid.npz")
    log.info("done: frames=%d deltas=%d rejected=%d missing_on_server=%d", counters.get("frames", 0),
             counters.get("deltas", 0), counters.get("proprio_rejected", 0), len(missing))
    return 0


FLAGS: dict[str, Flag] = {
    "connect": Flag(metavar="ENDPOINT"),
    "proprio": Flag(metavar="zenoh|FILE"),
    "state_dir": Flag(metavar="DIR"),
    "out": Flag(metavar="DIR"),
    "log_level": Flag(metavar="LEVEL"),
    "zenoh_password_file": Flag(metavar="FILE"),
    "tls_cert": Flag(metavar="PEM"),
    "tls_key": Flag(metavar="PEM"),
    "tls_ca": Flag(metavar="PEM"),
    "publish_period_s": Flag(aliases=("--publish-period",)),
    "status_period_s": Flag(aliases=("--status-period",)),
    "flush_timeout_s": Flag(aliases=("--flush-timeout",)),
    "applied_query_timeout_s": Flag(aliases=("--applied-query-timeout",)),
    "fault_drop": Flag(metavar="FRACTION"),
    "fault_duplicate": Flag(metavar="FRACTION"),
    "fault_reorder": Flag(metavar="FRACTION"),
    "fault_drop_after_t_s": Flag(aliases=("--fault-drop-after-t",)),
}
"""The flags' extras: names they had before the fields got their units, metavars (the rest is generated
from :class:`~agent.settings.AgentSettings`)."""


def build_parser() -> argparse.ArgumentParser:
    """Every field of :class:`~agent.settings.AgentSettings` as a flag (generated; see ``FLAGS``)."""
    p = argparse.ArgumentParser(
        prog="scout-agent",
        description="One scout: proprioceptive estimators, local grid, Zenoh publisher and state queryable. "
                    "Every option can also be set as SCOUTMAP_<OPTION> or in the --config TOML file.",
    )
    add_settings_arguments(p, AgentSettings, FLAGS)
    return p


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point: parse, load settings, run; errors become a message and an exit code."""
    args = build_parser().parse_args(argv)
    try:
        settings = load_settings(args.config, **overrides_from_args(AgentSettings, args))
    except SettingsError as err:
        print(f"scout-agent: {err}", file=sys.stderr)
        return 2
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    stop = StopFlag()
    stop.install()
    try:
        return run(settings, stop)
    except SettingsError as err:
        log.error("%s", err)
        return 2
    except AgentError as err:
        log.error("%s", err)
        return 1


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
