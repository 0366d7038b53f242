"""cofine: conformal LLM planners and CoFineLLM conformal fine-tuning.

Stages, in one-way order: envs -> prompts -> scoring -> conformal -> training -> experiments -> cli.
"""

__version__ = "0.1.0"
