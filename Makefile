# Sequential interaction landscapes on ROS 2: every user-facing command.
# `make run` and `make test` set everything up first (a venv in .venv), so two commands work on
# a fresh machine. Setup is re-run only when requirements.txt or a package's setup.py changes.
# No pip cache: on a small CI disk the cached wheels would double the install's footprint.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
PY     := $(BIN)/python
STAMP  := $(VENV)/.setup-stamp
PKG_DIRS := $(sort $(dir $(wildcard ros_ws/src/*/setup.py)))

# Knobs shared by the data, training and evaluation targets.
SCALE ?= full
SEED  ?= 0
DATA  ?= data/$(SCALE)-seed$(SEED)
# The motion-primitive demonstrations `make data` records beside its data set.
DEMOS ?= $(DATA)/primitive_demos
TASK  ?= ABCDEF
RTF   ?= 4.0
JOBS  ?= 2

# Every process started by make stays on this host unless the user says otherwise.
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export PYTHONUNBUFFERED := 1

.PHONY: setup test run data dataset train train-primitives eval eval-offline bench bench-data bench-lasa bench-primitives \
        bench-graph bench-perception eval-closed-loop discovery-server record clean-venv help

help:
	@echo "make run    - set up, then run the main job (learned closed loop, TASK= SEED= RTF= SCENARIO=)"
	@echo "make test   - set up, then run the test suite"
	@echo "make data [SCALE=tiny|small|full] [SEED=n]   - generate demonstration data sets"
	@echo "make bench (bench-data, bench-perception, bench-lasa, bench-primitives, bench-graph); make eval (eval-offline)"

$(STAMP): requirements.txt $(addsuffix setup.py,$(PKG_DIRS))
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --disable-pip-version-check --no-cache-dir -r requirements.txt
	$(BIN)/pip install --quiet --disable-pip-version-check --no-cache-dir --no-deps --no-build-isolation \
		$(addprefix -e ,$(PKG_DIRS))
	@touch $@

setup: $(STAMP)

test: setup
	$(PY) -m pytest -q tests

# The main job: one closed-loop episode of the launched graph, driven by the shipped models.
SCENARIO ?=
run: setup
	$(PY) scripts/run_episode.py --task $(TASK) --seed $(SEED) --rtf $(RTF) \
		$(if $(SCENARIO),--scenario $(SCENARIO))

data: setup
	$(PY) -m sim_bridge.offline.datagen --scale $(SCALE) --seed $(SEED) --out $(DATA) --jobs $(JOBS)
	nice -n 10 $(PY) -m sim_bridge.offline.teach --out $(DEMOS) --seed $(SEED)

# Teleoperation recordings (<id>.mcap + <id>.labels.json) -> a data set in the same format
# (docs/dataset_format.md, "Building a data set from recordings"); reruns skip what is done.
RECORDINGS ?= recordings
OUT ?= data/recorded-$(notdir $(abspath $(RECORDINGS)))
dataset: setup
	nice -n 10 $(PY) -m recordings.to_dataset $(RECORDINGS) --out $(OUT)

bench-data: setup
	$(PY) -m sim_bridge.offline.bench_data --seed $(SEED)

bench-perception: setup
	$(PY) -m perception.offline.bench_perception --seed $(SEED)

bench-primitives: setup
	nice -n 10 $(PY) -m sim_bridge.offline.bench_controller --seed $(SEED)

bench-lasa: setup
	nice -n 10 $(PY) -m dsp_primitives.offline.lasa_bench --seed $(SEED)

# Learning core (docs/models.md): every model from $(DATA) into models/, then Table 1.
MODELS  ?= models
THREADS ?= 1
# Where eval-offline writes <data set>/table1.{md,json}: results/offline holds the whole grid
# of a `make train`; OFFLINE_OUT=results/offline/shipped reproduces the shipped files' tables.
OFFLINE_OUT ?= results/offline
# TRAIN_ARGS passes trainer options, e.g. TRAIN_ARGS="--tasks C ABC" for a data set of some tasks
# only (one built from recordings). A data set without primitive demonstrations (recordings
# have none) trains no primitives: the graph keeps running the shipped ones.
TRAIN_ARGS ?=
train: setup
	nice -n 10 $(PY) -m symbol_predictor.offline.train --data $(DATA) --out $(MODELS) --threads $(THREADS) \
		--jobs $(JOBS) $(TRAIN_ARGS)
	@if [ -f $(DEMOS)/index.json ]; then \
		echo nice -n 10 $(PY) -m dsp_primitives.offline.fit_primitives --demos $(DEMOS) --out $(MODELS)/primitives; \
		nice -n 10 $(PY) -m dsp_primitives.offline.fit_primitives --demos $(DEMOS) --out $(MODELS)/primitives; \
	else echo "train: no primitive demonstrations in $(DEMOS); no motion primitives trained"; fi

# Only the motion primitives (seconds): $(DEMOS) from `make data` -> models/primitives.
train-primitives: setup
	nice -n 10 $(PY) -m dsp_primitives.offline.fit_primitives --demos $(DEMOS) --out $(MODELS)/primitives

eval-offline: setup
	nice -n 10 $(PY) -m symbol_predictor.offline.eval_offline --data $(DATA) --models $(MODELS) \
		--out $(OFFLINE_OUT) --threads $(THREADS)

# The node graph's timing with both cores loaded (docs/interfaces.md); ~2.5 min.
bench-graph: setup
	$(PY) scripts/bench_graph.py

# Every speed and quality benchmark, each ending with its own JSON line.
bench: bench-data bench-perception bench-lasa bench-primitives bench-graph

# Closed-loop evaluation through the launched graph (docs/evaluation.md): Table 2, perturbations
# (Fig. 6), forced wrong symbol (Fig. 11), ablations, multi-task, blocks. Scenes come from seed
# 1000 + SEED (the training data used seeds 0 and 7); finished episodes are not re-run.
SUITE ?= main,perturb
PERTURB_RUNS ?= 5
EVAL_ARGS ?=
RUNS  ?= 20
TASKS ?= C,ABC,ABCD,ABCDEF
eval-closed-loop: setup
	nice -n 5 $(PY) scripts/eval_closed_loop.py --suite $(SUITE) --runs $(RUNS) --perturb-runs $(PERTURB_RUNS) --tasks $(TASKS) \
		--seed $$((1000 + $(SEED))) --rtf $(RTF) --jobs $(JOBS) --models $(MODELS) $(EVAL_ARGS)

# Model quality on the data sets (the closed-loop evaluation joins with its issue).
eval: eval-offline

# Teleoperated recordings by the scripted operator through launch/record.yaml (scripts/record.py):
# RECORDINGS/<id>.mcap + .scene.json + .operator.json per episode; finished episodes are skipped.
EPISODES   ?= 1
RECORDINGS ?= recordings
RECORD_RTF ?= 1.0
record: setup
	$(PY) scripts/record.py --tasks $(TASK) --episodes $(EPISODES) --seed $(SEED) \
		--out $(RECORDINGS) --rtf $(RECORD_RTF)

# The labelling page on RECORDINGS (docs/labelling.md): open http://127.0.0.1:$(LABEL_PORT)/.
LABEL_PORT ?= 8765
.PHONY: label
label: setup
	$(BIN)/sil-label $(RECORDINGS) --port $(LABEL_PORT)

# A Fast DDS discovery server for a multi-host graph (docs/launcher.md). The wheel's binary does
# not find its own libraries, hence the library path. DISCOVERY_ARGS e.g. -i 0 -l 192.168.1.10 -p 11811
DISCOVERY_ARGS ?= -i 0 -l 127.0.0.1 -p 11811
discovery-server: setup
	LD_LIBRARY_PATH=$(VENV)/lib:$(VENV)/lib/python3.11/site-packages/ros_fastrtps.libs$${LD_LIBRARY_PATH:+:$$LD_LIBRARY_PATH} \
		$(BIN)/fast-discovery-server $(DISCOVERY_ARGS)

clean-venv:
	rm -rf $(VENV)
