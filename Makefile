# vitac-tracing: the two commands are `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
RUNTIME_VENV := .venv-runtime
# CPU build on these machines' local disk; a different spec may pull a multi-GB CUDA build.
TORCH_SPEC ?= torch==2.13.0

.PHONY: test demo setup setup-runtime system-deps sim-model ablation clean

$(VENV)/.installed: pyproject.toml
	test -x $(VENV)/bin/python || $(PYTHON) -m venv $(VENV)
	$(VENV)/bin/pip install -q --upgrade pip setuptools wheel
	$(VENV)/bin/pip install -q "$(TORCH_SPEC)"
	$(VENV)/bin/pip install -q -e '.[train,dev]'
	touch $@

$(RUNTIME_VENV)/.installed: pyproject.toml
	test -x $(RUNTIME_VENV)/bin/python || $(PYTHON) -m venv $(RUNTIME_VENV)
	$(RUNTIME_VENV)/bin/pip install -q --upgrade pip
	$(RUNTIME_VENV)/bin/pip install -q -e .
	touch $@

setup: $(VENV)/.installed
setup-runtime: $(RUNTIME_VENV)/.installed

# Headless Chromium for the dashboard test (Debian package); best effort when not root.
system-deps:
	@command -v chromium >/dev/null 2>&1 || { \
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null; \
	  else echo "note: chromium not installed; the dashboard test will be skipped"; fi; }

test: $(VENV)/.installed system-deps
	$(VENV)/bin/python -m pytest -q

demo: $(RUNTIME_VENV)/.installed
	$(RUNTIME_VENV)/bin/python -m vitac.demo

# The paper's Table I ablation in simulation (train/ablation.py): six variants trained on the
# same sim demonstrations, each evaluated with 100 trials. Hours on a CPU; a reduced run:
#   make ablation ABLATION_ARGS="--episodes 6 --epochs 20 --trials 5 --image-size 64"
ABLATION_ARGS ?=
ablation: $(VENV)/.installed
	$(VENV)/bin/python -m vitac.train.ablation --out ablation $(ABLATION_ARGS)

clean:
	rm -rf $(VENV) $(RUNTIME_VENV) build dist *.egg-info
