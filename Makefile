# vitac-tracing: the two commands are `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
RUNTIME_VENV := .venv-runtime
# CPU build on these machines' local disk; a different spec may pull a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0

.PHONY: test demo setup setup-runtime system-deps sim-model sim-model-mujoco ablation ablation-mujoco clean lerobot-venv

# -qq on the editable installs: setuptools prints an "Editable installation" notice for every
# package-dir-mapped editable install (vitac.runtime -> runtime/); errors still show.
$(VENV)/.installed: pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip setuptools wheel
	$(VENV)/bin/pip install -q "$(TORCH_SPEC)"
	$(VENV)/bin/pip install -qq -e '.[train,dev]'
	touch $@

$(RUNTIME_VENV)/.installed: pyproject.toml
	test -x $(RUNTIME_VENV)/bin/python || $(PYTHON) -m venv $(RUNTIME_VENV)
	$(RUNTIME_VENV)/bin/pip install -q --upgrade pip
	$(RUNTIME_VENV)/bin/pip install -qq -e .
	touch $@

# LeRobot's ACT in its own venv (it pins torch < 2.11 and needs torchvision): `vitac bench train`
# runs it beside ours when present. About 6 GB (a CUDA build of torch 2.9.1 on x86_64); not in CI.
LEROBOT_VENV := .venv-lerobot
lerobot-venv:
	test -x $(LEROBOT_VENV)/bin/python || $(PYTHON) -m venv $(LEROBOT_VENV)
	$(LEROBOT_VENV)/bin/pip install -q "torch==2.9.1" "torchvision==0.24.1" "lerobot==0.4.4"

setup: $(VENV)/.installed
setup-runtime: $(RUNTIME_VENV)/.installed

# Headless Chromium for the dashboard test (Debian package); best effort when not root.
system-deps:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else echo "note: chromium not installed; the dashboard test will be skipped"; fi; }
	@ldconfig -p 2>/dev/null | grep -q 'libEGL_mesa.so' || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libegl1 libegl-mesa0 libgl1-mesa-dri >/dev/null; \
	  else echo "note: EGL (libegl1 libegl-mesa0 libgl1-mesa-dri) not installed; MuJoCo rendering tests will fail"; fi; }

test: $(VENV)/.installed system-deps
	$(VENV)/bin/python -m pytest -q

demo: $(RUNTIME_VENV)/.installed
	$(RUNTIME_VENV)/bin/python -m vitac.demo

# The paper's Table I ablation in simulation (train/ablation.py): six variants trained on the
# same sim demonstrations as the bundled policy (seed 100, 400 epochs),
# each evaluated with 100 trials. Hours on a CPU; a reduced run:
#   make ablation ABLATION_ARGS="--episodes 6 --epochs 20 --trials 5 --image-size 64"
ABLATION_ARGS ?= --collect-seed 100 --epochs 400
ablation: $(VENV)/.installed
	$(VENV)/bin/python -m vitac.train.ablation --out ablation $(ABLATION_ARGS)

# The same on the MuJoCo physics engine (issue 17), with sim-model-mujoco's recipe up to session 11 (A:
# every object at its preset length, no start share; the ablation collects with one length jitter for
# all objects, and the rods trace best without one): 20 demos per seen object, the expert's failures
# set aside, 500 epochs, the controller's table floor in the evaluation, 25 trials x 4 objects = 100
# per variant. About 5 h on this 2-core machine (from the steps timed in sessions 7-9: 25 min to
# collect, ~30 min to train and ~17 min to evaluate a variant); a reduced run:
#   make ablation-mujoco ABLATION_MJ_ARGS="--episodes 2 --epochs 2 --trials 1 --image-size 64 --variants ours,no_tactile"
ABLATION_MJ_ARGS ?= --episodes 20 --epochs 500 --trials 25
ablation-mujoco: $(VENV)/.installed
	$(VENV)/bin/python -m vitac.train.ablation --out ablation-mujoco --engine mujoco --collect-seed 100 \
	  --set-aside-failures --eval-set min_tcp_height_m=0.021 --max-duration 40 --workers 2 $(ABLATION_MJ_ARGS)

# The bundled simulator policy, produced with the project's own commands only:
# 25 scripted-expert demos per seen object -> `small` training -> verified ONNX export ->
# a 50-trial-per-object closed-loop evaluation on all six objects written beside it.
SIM_DATA ?= data/sim-seen
SIM_RUN ?= runs/sim-small
SIM_MODEL := runtime/assets/sim_policy.onnx
sim-model: $(VENV)/.installed
	$(VENV)/bin/vitac sim collect --out $(SIM_DATA) --episodes 25 --image-size 96 --seed 100 --workers 2 --overwrite
	$(VENV)/bin/vitac train --data $(SIM_DATA) --config small --epochs 400 --out $(SIM_RUN) --plot
	$(VENV)/bin/vitac export $(SIM_RUN) --out $(SIM_MODEL) --data $(SIM_DATA)
	$(VENV)/bin/vitac model info $(SIM_MODEL) --json > runtime/assets/sim_policy.json
	$(VENV)/bin/vitac eval --model $(SIM_MODEL) --objects all --trials 50 --seed 0 --workers 2 \
	  --json --plot runtime/assets/sim_policy_eval.png > runtime/assets/sim_policy_eval.json

# The policy trained and evaluated on the MuJoCo physics engine (issue 17; docs/simulator-mujoco.md,
# "Session 16"): the expert's successful demonstrations of the four seen objects at their preset
# lengths (failed demos, the ones the controller's capsule check would stop included, are set aside in
# $(MJ_DATA)/failed; session 12's hems up to 15 % shorter taught the head the towel's mean length: it
# stopped at 0.93); `small` training with a quarter of the chunk starts in each episode's first second
# (data.start_share); verified export; the stop rule written into the model (the tactile end from
# Î >= 0.8: the unseen objects' ends, which the head cannot price); 20 trials per object, seen and
# unseen, on MuJoCo (0.3-0.7x real time here), the controller's table floor at the rods' demonstrated
# 21 mm (min_tcp_height_m). About 70 min on this 2-core machine (session 16: collections 11 + 8 min,
# training 18 min, evaluation 30 min).
MJ_DATA ?= data/sim-mujoco
MJ_RUN ?= runs/sim-mujoco
MJ_MODEL ?= runs/sim-mujoco/policy.onnx
MJ_COLLECT = $(VENV)/bin/vitac sim collect --engine mujoco --out $(MJ_DATA) --episodes 20 --image-size 96 \
	  --seed 100 --workers 2 --overwrite --set-aside-failures
sim-model-mujoco: $(VENV)/.installed
	$(MJ_COLLECT) --objects cable,shoelace,towel,cloth
	$(VENV)/bin/vitac train --data $(MJ_DATA) --config small --set data.start_share=0.25 --epochs 500 --out $(MJ_RUN) --plot
	$(VENV)/bin/vitac export $(MJ_RUN) --out $(MJ_MODEL) --data $(MJ_DATA)
	$(VENV)/bin/vitac model stop-rule $(MJ_MODEL) --set tactile_end_gate=0.8 \
	  --note "tactile end from 0.8 (docs/simulator-mujoco.md, sessions 13 and 16)"
	$(VENV)/bin/vitac eval --engine mujoco --model $(MJ_MODEL) --objects cable,shoelace,towel,cloth,rope,napkin --trials 20 --seed 0 \
	  --set min_tcp_height_m=0.021 --workers 2 --max-duration 40 --json --plot $(MJ_RUN)/eval.png > $(MJ_RUN)/eval.json

clean:
	rm -rf $(VENV) $(RUNTIME_VENV) build dist *.egg-info
