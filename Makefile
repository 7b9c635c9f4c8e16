# genmcmc — the two first commands on a fresh machine are `make demo` and `make test`.
PYTHON ?= python3
DEPS := torch, torchvision, lightning, hydra, sklearn, matplotlib, tqdm
# The package and its runtime deps import (from its metadata, not just from this folder).
HAVE_PKG := $(PYTHON) -c "import importlib.metadata as m; m.version('genmcmc'); import $(DEPS)"
HAVE_DEV := $(PYTHON) -c "import importlib.metadata as m; m.version('genmcmc'); import $(DEPS), pytest, arviz"

.PHONY: install install-dev install-bench install-notebooks demo demo-mcmc demo-render test test-all lint notebooks bench bench-quick bench-peers

install:
	@$(HAVE_PKG) 2>/dev/null || $(PYTHON) -m pip install -e .

install-dev:
	@$(HAVE_DEV) 2>/dev/null && $(PYTHON) -m ruff --version >/dev/null 2>&1 || $(PYTHON) -m pip install -e ".[dev]"

# The peers of the side-by-side benchmarks (JAX, BlackJAX, NumPyro, Pyro, diffusers, TorchEBM):
# the [bench] extra.
install-bench: install
	@$(PYTHON) -c "import jax, blackjax, numpyro, optax, pyro, diffusers, torchebm" 2>/dev/null || $(PYTHON) -m pip install -e ".[bench]"

# jupytext, nbclient and a Jupyter kernel: the [notebooks] extra.
install-notebooks: install
	@$(PYTHON) -c "import jupytext, nbclient, ipykernel" 2>/dev/null || $(PYTHON) -m pip install -e ".[notebooks]"

DEMO := outputs/demo

# The main job: DDPM on the 8x8 digits (about 4 minutes on 2 CPU cores), then 64 samples from
# its checkpoint with DDIM; image grids in $(DEMO)/train/samples.png and $(DEMO)/sample/samples.png.
demo: install
	rm -rf $(DEMO)
	$(PYTHON) train.py hydra.run.dir=$(DEMO)/train
	$(PYTHON) sample.py ckpt_path=$(DEMO)/train/checkpoints/last.ckpt num_samples=64 hydra.run.dir=$(DEMO)/sample

# The sampler registry on a plain target: HMC on the banana.
demo-mcmc: install
	$(PYTHON) sample.py target=banana sampler=hmc sampler.target_accept=0.9 num_chains=256 num_samples=2000 num_warmup=1000

# The renderer: PSSMLT (the registry's mh on primary samples) on the caustic scene, ~80 s;
# image.png / image.pfm / image.npy in outputs/demo/render.
demo-render: install
	$(PYTHON) sample.py target=render scene=caustic sampler=mh render.method=pssmlt render.spp=64 render.width=256 render.height=192 hydra.run.dir=$(DEMO)/render

test: install-dev
	$(PYTHON) -m pytest -q

test-all: install-dev install-notebooks
	$(PYTHON) -m pytest -q -m "slow or not slow"

# Regenerate notebooks/NN_name.ipynb from their percent sources and execute them (figures to
# docs/img/); NAMES="02_mcmc 03_rendering" builds some.
notebooks: install-notebooks
	$(PYTHON) notebooks/build.py $(NAMES)

lint: install-dev
	$(PYTHON) -m ruff check .

bench: install bench-peers
	$(PYTHON) benchmarks/samplers.py
	$(PYTHON) benchmarks/optim.py
	$(PYTHON) benchmarks/generative.py
	$(PYTHON) benchmarks/loops.py
	$(PYTHON) benchmarks/render.py

# Every benchmark's smoke run (tiny settings, prints only, RESULTS.md untouched; 15-20 minutes):
# checks that `make bench` (hours) will run here.
bench-quick: install-bench
	$(PYTHON) benchmarks/samplers.py --quick
	$(PYTHON) benchmarks/samplers.py --peers --quick
	$(PYTHON) benchmarks/samplers.py --interleaved --quick
	$(PYTHON) benchmarks/optim.py --quick
	$(PYTHON) benchmarks/generative.py --quick --work-dir /tmp/genmcmc_bench_quick
	$(PYTHON) benchmarks/loops.py --quick --work-dir /tmp/genmcmc_bench_quick/loops
	$(PYTHON) benchmarks/render.py --quick

# NUTS / ChEES / HMC / MALA against NumPyro, BlackJAX and Pyro (about 35 minutes on 2 cores), then
# the rotated Gaussian against BlackJAX's ChEES interleaved (2 minutes).
bench-peers: install-bench
	$(PYTHON) benchmarks/samplers.py --peers
	$(PYTHON) benchmarks/samplers.py --interleaved
