"""The conformal help-asking planner in closed loop (paper §2), its robot interface and rendering."""

from cofine.planner.helpers import (
    BotExpert,
    HelpAbandoned,
    Helper,
    HelpRequest,
    OracleHelper,
    TerminalHelper,
)
from cofine.planner.loop import HALT_REASONS, Episode, StepRecord, run_episode, run_episodes, summarize
from cofine.planner.robot import Observation, Robot, SimRobot, StepResult
from cofine.planner.scene import Scene, scene_of

__all__ = [
    "HALT_REASONS",
    "BotExpert",
    "Episode",
    "HelpAbandoned",
    "HelpRequest",
    "Helper",
    "Observation",
    "OracleHelper",
    "Robot",
    "Scene",
    "SimRobot",
    "StepRecord",
    "StepResult",
    "TerminalHelper",
    "run_episode",
    "run_episodes",
    "scene_of",
    "summarize",
]
