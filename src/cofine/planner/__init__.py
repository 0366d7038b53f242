"""The conformal help-asking planner in closed loop (paper §2): a task interface, the loop, helpers, rendering.

:class:`Task` is what the loop drives (a prompt and K options per step); :func:`run_task` /
:func:`run_tasks` run it with a scorer, a δ (a calibration or predictor) and a helper. BabyAI's
:class:`SimRobot` is one Task; :func:`run_episodes` runs any BabyAI :class:`Robot` the same way.
"""

from cofine.planner.helpers import (
    BotExpert,
    HelpAbandoned,
    Helper,
    HelpRequest,
    OracleHelper,
    TerminalHelper,
)
from cofine.planner.loop import (
    HALT_REASONS,
    Episode,
    HasDelta,
    PromptScorer,
    StepRecord,
    run_episode,
    run_episodes,
    run_task,
    run_tasks,
    summarize,
)
from cofine.planner.robot import BabyAITask, Observation, Robot, RobotTask, SimRobot, StepResult
from cofine.planner.scene import Scene, scene_of
from cofine.planner.task import Task

__all__ = [
    "HALT_REASONS",
    "BabyAITask",
    "BotExpert",
    "Episode",
    "HasDelta",
    "HelpAbandoned",
    "HelpRequest",
    "Helper",
    "Observation",
    "OracleHelper",
    "PromptScorer",
    "Robot",
    "RobotTask",
    "Scene",
    "SimRobot",
    "StepRecord",
    "StepResult",
    "Task",
    "TerminalHelper",
    "run_episode",
    "run_episodes",
    "run_task",
    "run_tasks",
    "scene_of",
    "summarize",
]
