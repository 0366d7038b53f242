"""The paper's six primitive actions (§4.1 (b), Appendix A); index = option number in the prompt."""

ACTIONS: tuple[str, ...] = (
    "turn left",
    "turn right",
    "go forward",
    "pick up object",
    "drop object",
    "toggle",
)
NUM_ACTIONS = len(ACTIONS)
OPTION_TEXTS: tuple[str, ...] = tuple(str(i) for i in range(NUM_ACTIONS))  # "0".."5"

# whose actions label a BabyAI scenario's steps: minigrid's BabyAIBot (the paper's expert, the default) or
# the exact shortest-plan expert (cofine.envs.optimal); kept here so that light modules (the experiment
# config and sweep) can name them without importing the environments
EXPERTS: tuple[str, ...] = ("bot", "optimal")
DEFAULT_EXPERT = EXPERTS[0]

# what a training step's truth is (TrainConfig.labels, methods.labels): the dataset's action at every step
# (the paper's, the default) or the optimal set O(t) of a dataset that carries it
LABEL_KINDS: tuple[str, ...] = ("expert", "optimal_set")
PAPER_LABELS = LABEL_KINDS[0]
