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
