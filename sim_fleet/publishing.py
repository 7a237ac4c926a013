"""The Zenoh side of a simulated scout: the same :class:`agent.node.AgentNode` a real robot runs."""

from __future__ import annotations

from pathlib import Path

from agent.node import AgentNode
from agent.pipeline import ScoutPipeline
from agent.settings import AgentSettings
from sim_fleet.fleet import ScoutJob


def open_node(job: ScoutJob, pipeline: ScoutPipeline) -> AgentNode:
    """An open node publishing ``pipeline``'s grid; the caller steps the pipeline and calls ``poll``."""
    settings = AgentSettings(
        mission=job.mission, agent=job.agent, robot=job.robot, connect=list(job.connect),
        publish_period_s=job.publish_period_s, state_dir=Path(job.state_dir) if job.state_dir else None,
        res_m=job.res_m, gia_support=job.gia_support,
    )
    return AgentNode(settings, pipeline).open()
