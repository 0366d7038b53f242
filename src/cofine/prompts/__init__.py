"""Prompts ℓ(t) for the LLM planner (paper §4.1 "Prompt Description", Appendix A)."""

from cofine.prompts.episodes import episode_from_record, episodes_from_records, mcq_prompt
from cofine.prompts.observation import STYLES, compact_observation, paper_observation
from cofine.prompts.prompt import PROMPT_END, build_prompt, check_style, prompt_styles, scenario_prompts

__all__ = [
    "PROMPT_END",
    "STYLES",
    "build_prompt",
    "check_style",
    "compact_observation",
    "episode_from_record",
    "episodes_from_records",
    "mcq_prompt",
    "paper_observation",
    "prompt_styles",
    "scenario_prompts",
]
