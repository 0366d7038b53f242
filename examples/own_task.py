import random
import sys
import tempfile
from pathlib import Path

from cofine.conformal import ConformalPredictor
from cofine.episodes import Episode, Step, write_episodes
from cofine.prompts import mcq_prompt
from cofine.scoring import Scorer, load_model
from cofine.training import load_train_config, train

MODEL = sys.argv[1] if len(sys.argv) > 1 else "embedded"  # or a Hugging Face id, a folder, "tiny"
TOOLS = {"slice the bread": "knife", "stir the soup": "spoon", "beat the eggs": "whisk", "serve the stew": "ladle"}
rng = random.Random(0)

episodes = []
for i in range(90):  # a kitchen task: three questions per episode, four tools in a shuffled order each
    steps = []
    for goal in rng.sample(list(TOOLS), 3):
        opts = rng.sample(list(TOOLS.values()), 4)  # the prompt lists them under their labels 0-3
        steps.append(Step(mcq_prompt(f"To {goal}, which tool?", opts), tuple(opts), opts.index(TOOLS[goal])))
    episodes.append(Episode(f"k{i}", "kitchen", tuple(steps)))
train_eps, cal_eps, val_eps = episodes[:40], episodes[40:70], episodes[70:]


def report(name: str, scorer: Scorer) -> None:
    cp = ConformalPredictor(scorer, alpha=0.1).calibrate(cal_eps)  # Algorithm 1 on the calibration episodes
    m, first = cp.evaluate(val_eps), val_eps[0].steps[0]
    in_set = cp.predict_sets(scorer.score_episodes(val_eps[:1]))[0][0]
    print(f"{name}: delta {cp.delta:.3f}, set size {m['set_size']:.2f}, help rate {m['help_rate']:.0%}, C(t) of a step "
          f"{[o for o, keep in zip(first.options, in_set, strict=True) if keep]}, right: {first.options[first.answer]}")


report("pre-trained", Scorer(load_model(MODEL), progress=False))
folder = Path(tempfile.mkdtemp())
write_episodes(folder / "train.jsonl", train_eps), write_episodes(folder / "cal.jsonl", cal_eps)
cfg = load_train_config(None, [f"model.name={MODEL}", f"data.train={folder / 'train.jsonl'}", "method.name=cofine",
                               f"data.cal={folder / 'cal.jsonl'}", "conformal.alpha=0.1", "conformal.K=1", "optim.epochs=3",
                               "optim.steps_per_epoch=10", "optim.lr=1e-4", "curriculum=off", "lora.top_layers=2", "progress=false"])
run = train(cfg, folder / "run")  # Algorithm 2: LoRA, delta every K epochs, checkpoints, the adapter
report("CoFine", Scorer(load_model(MODEL, adapter=str(run / "adapter")), progress=False))
