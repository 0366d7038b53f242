"""A task of your own: 4 options per step, scored, calibrated, fine-tuned with CoFine through cofine's train()."""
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


def episode(i: int) -> Episode:  # three questions over four tools in a shuffled order; the answer is an index
    steps = []
    for goal in rng.sample(list(TOOLS), 3):
        options = rng.sample(list(TOOLS.values()), 4)
        prompt = mcq_prompt(f"You are cooking. To {goal}, which tool do you pick up?", options)
        steps.append(Step(prompt, tuple(options), options.index(TOOLS[goal])))
    return Episode(f"kitchen-{i:03d}", "kitchen", tuple(steps))


train_eps, cal_eps, val_eps = ([episode(i) for i in range(n)] for n in (40, 30, 20))


def report(name: str, scorer: Scorer) -> None:
    cp = ConformalPredictor(scorer, alpha=0.1).calibrate(cal_eps)  # Algorithm 1 on the calibration episodes
    m, step = cp.evaluate(val_eps), val_eps[0].steps[0]
    in_set = cp.predict_sets(scorer.score_episodes(val_eps[:1]))[0][0]
    print(f"{name}: delta {cp.delta:.3f}, set size {m['set_size']:.2f}, help rate {m['help_rate']:.0%}, "
          f"C(t) of a step {[o for o, keep in zip(step.options, in_set, strict=True) if keep]}, right: {step.options[step.answer]}")


report("pre-trained", Scorer(load_model(MODEL), progress=False))
folder = Path(tempfile.mkdtemp())
write_episodes(folder / "train.jsonl", train_eps), write_episodes(folder / "cal.jsonl", cal_eps)
cfg = load_train_config(None, [f"model.name={MODEL}", f"data.train={folder / 'train.jsonl'}",
                               f"data.cal={folder / 'cal.jsonl'}", "method.name=cofine", "optim.epochs=3",
                               "optim.steps_per_epoch=10", "optim.lr=1e-4", "conformal.K=1", "conformal.alpha=0.1",
                               "curriculum=off", "lora.top_layers=2", "progress=false"])
run = train(cfg, folder / "run")  # Algorithm 2: LoRA, delta every K epochs, checkpoints, the adapter
report("CoFine", Scorer(load_model(MODEL, adapter=str(run / "adapter")), progress=False))
