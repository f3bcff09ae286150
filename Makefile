# socnav-data: the pipeline's map. `make help` lists the targets; each stage target is one `socnav` call.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SUDO := $(shell [ "$$(id -u)" -eq 0 ] || echo sudo)
APT_PACKAGES := libusb-1.0-0
OPTIONAL_APT := gcc
OPTIONAL_WHY := grid A* then uses its slower scipy backend (same paths)
WORKERS ?= 2
DEMO_OUT ?= data/demo
EPISODES ?= $(DEMO_OUT)/episodes
SAMPLES ?= data/samples
DATA ?= $(DEMO_OUT)/samples
PYTEST_ARGS ?=
LOGS ?= $(DEMO_OUT)/logs
LOGS_PRESET ?= scand_spot
LOG_EPISODES ?= data/real_episodes
MAP ?= $(DEMO_OUT)/sim/maps/city.yaml
NETWORK ?= $(DEMO_OUT)/sim/maps/city_network.geojson
PLAN_OUT ?= data/sim/trajectories
PLAN_PRESET ?= small
PLAN_ARGS ?=
SCENE ?= $(MAP)
SIM_EPISODES ?= data/sim/episodes
SIM_SAMPLES ?= data/sim/samples
SIM_LABELS ?= data/sim/traversability
FRAME_SOURCES ?= $(DEMO_OUT)/sim/episodes
TASK ?= data/annotation_task
ANNOTATIONS ?= $(TASK)
HUMAN_LABELS ?= data/human_traversability
SELECT_ARGS ?=
IMPORT_ARGS ?=
RENDER_PRESET ?= default
RENDER_ARGS ?=
VIDEOS ?= videos
FRAMES ?= data/frames
VIDEO_EPISODES ?= data/video_episodes
VIDEO_ARGS ?=
TRAIN_DATA ?= $(DEMO_OUT)/samples
RUN ?= data/runs/tiny
TRAIN_PRESET ?= tiny
TRAIN_ARGS ?=
EVAL_OUT ?= $(RUN)/eval
REPORT ?= $(DATA)/report.html
EXPORT_FORMAT ?= lerobot
EXPORT_OUT ?= data/exports/$(EXPORT_FORMAT)
BROWSER_APT := chromium fonts-dejavu-core

.PHONY: help setup setup-browser setup-ray setup-interop demo test test-slow logs sim video samples select-frames import-polygons validate stats report export train evaluate bench lint clean

help:  ## list the targets
	@grep -E '^[a-z-]+:.*## ' $(MAKEFILE_LIST) | awk -F ':.*## ' '{printf "  make %-10s %s\n", $$1, $$2}'

setup: $(STAMP)  ## create .venv and install everything (apt packages too), idempotently

$(STAMP): pyproject.toml
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing apt packages:$$missing"; \
	  ($(SUDO) apt-get update -qq && $(SUDO) DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing) \
	    || { echo "could not install$$missing: install them with apt-get, then rerun make"; exit 1; }; \
	fi
	@for p in $(OPTIONAL_APT); do dpkg -s $$p >/dev/null 2>&1 || { echo "installing optional apt package $$p"; \
	  ($(SUDO) apt-get install -y -qq $$p >/dev/null 2>&1) || echo "could not install $$p: $(OPTIONAL_WHY)"; }; done
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q -e '.[dev]'
	@touch $(STAMP)

setup-browser:  ## Debian's Chromium, for the report's browser test (a slow test; skipped without it)
	@command -v chromium >/dev/null 2>&1 || { echo "installing $(BROWSER_APT)"; \
	  $(SUDO) apt-get update -qq && $(SUDO) DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $(BROWSER_APT); }

setup-ray: setup  ## Ray, for --engine ray (a cluster, or an embedded one) and its tests
	$(BIN)/pip install -q -e '.[dev,ray]'

setup-interop: setup  ## DuckDB, Polars and Hugging Face datasets, for the slow tests that read our shards with them
	$(BIN)/pip install -q -e '.[dev,interop]'

demo: setup  ## synthetic Episodes + SCAND-like bags (convert_logs) -> validated shards; a city map (plan) in data/demo
	$(BIN)/socnav demo --out $(DEMO_OUT) --workers $(WORKERS)

test: setup  ## the fast test suite
	$(BIN)/pytest -m "not slow" -n 2 $(PYTEST_ARGS)

test-slow: setup  ## heavy end-to-end tests (CI runs them too)
	$(BIN)/pytest -m slow $(PYTEST_ARGS)

logs: setup  ## stage convert_logs: LOGS (bags, .h5, teleop; default the demo's bags) -> LOG_EPISODES
	@test -e $(LOGS) || { echo "no $(LOGS): run 'make demo' first, or pass LOGS=path/to/bags LOGS_PRESET=scand_jackal"; exit 1; }
	$(BIN)/socnav convert-logs $(LOGS) --preset $(LOGS_PRESET) --out $(LOG_EPISODES) --workers $(WORKERS)

sim: setup  ## D_sim: plan (MAP + NETWORK) -> render (SCENE: the map or a mesh) -> build-samples + traversability labels, each validated
	@test -e $(MAP) || { echo "no $(MAP): run 'make demo' first, or pass MAP=path/to/map.yaml [NETWORK=net.geojson] [SCENE=mesh.ply]"; exit 1; }
	$(BIN)/socnav plan $(MAP) $(if $(NETWORK),--road-network $(NETWORK)) --out $(PLAN_OUT) --preset $(PLAN_PRESET) $(PLAN_ARGS)
	$(BIN)/socnav validate $(PLAN_OUT)
	$(BIN)/socnav render $(PLAN_OUT) --scene $(SCENE) --out $(SIM_EPISODES) --preset $(RENDER_PRESET) --workers $(WORKERS) $(RENDER_ARGS)
	$(BIN)/socnav build-samples $(SIM_EPISODES) --out $(SIM_SAMPLES) --workers $(WORKERS)
	$(BIN)/socnav validate $(SIM_SAMPLES) --workers $(WORKERS)
	$(BIN)/socnav traversability $(SIM_EPISODES) --out $(SIM_LABELS) --workers $(WORKERS)
	$(BIN)/socnav validate $(SIM_LABELS) --workers $(WORKERS)

video: setup  ## stages extract_frames + reconstruct_sfm: VIDEOS (files or folder) -> FRAMES -> VIDEO_EPISODES (VIDEO_ARGS: e.g. --intrinsics, --depth)
	@test -e $(VIDEOS) || { echo "no $(VIDEOS): pass VIDEOS=path/to/videos (or run 'make demo': data/demo/video/street.mp4)"; exit 1; }
	$(BIN)/socnav extract-frames $(VIDEOS) --out $(FRAMES) --workers $(WORKERS)
	$(BIN)/socnav reconstruct $(FRAMES) --out $(VIDEO_EPISODES) --workers $(WORKERS) $(VIDEO_ARGS)

samples: setup  ## stage build_samples: EPISODES -> SAMPLES shards
	$(BIN)/socnav build-samples $(EPISODES) --out $(SAMPLES) --workers $(WORKERS)

select-frames: setup  ## stage select_frames: FRAME_SOURCES (Episodes or samples) -> TASK (LabelMe + COCO annotation task)
	$(BIN)/socnav select-frames $(FRAME_SOURCES) --out $(TASK) --workers $(WORKERS) $(SELECT_ARGS)

import-polygons: setup  ## stage import_polygons: ANNOTATIONS (LabelMe/COCO/CVAT; default TASK's labelme/) -> HUMAN_LABELS, validated
	$(BIN)/socnav import-polygons $(ANNOTATIONS) --frames $(TASK) --out $(HUMAN_LABELS) $(IMPORT_ARGS)
	$(BIN)/socnav validate $(HUMAN_LABELS)

validate: setup  ## validate DATA: one dataset, or a folder of them, each by its kind (default: the demo's shards)
	$(BIN)/socnav validate $(DATA) --workers $(WORKERS)

stats: setup  ## stats.json of DATA (build-samples writes it too): mergeable feature, tag, category, image statistics
	$(BIN)/socnav stats $(DATA)

report: setup  ## the HTML report of DATA -> REPORT (self-contained; open it in a browser)
	$(BIN)/socnav report $(DATA) --out $(REPORT)

export: setup  ## DATA (samples or Episodes) -> EXPORT_OUT as EXPORT_FORMAT (lerobot | vint)
	$(BIN)/socnav export $(DATA) --format $(EXPORT_FORMAT) --out $(EXPORT_OUT)

train: setup  ## stage train: TRAIN_DATA shards -> RUN (TRAIN_PRESET tiny|small|regression|pretrain|finetune, TRAIN_ARGS e.g. --steps 2000 --device cuda)
	$(BIN)/socnav train $(TRAIN_DATA) --out $(RUN) --preset $(TRAIN_PRESET) $(TRAIN_ARGS)

evaluate: setup  ## stage evaluate: RUN on the test split of TRAIN_DATA -> EVAL_OUT (metrics.json, table.md, predictions.parquet)
	$(BIN)/socnav evaluate $(RUN) $(TRAIN_DATA) --out $(EVAL_OUT)

bench: setup  ## benchmarks: shards, validate, convert_logs, grid A* (vs networkx, OMPL), plan (city map), video (SfM), train, render, SAFE-GRPO, polygons
	$(BIN)/python bench/shards.py; s=$$?; $(BIN)/python bench/validate.py || s=1; $(BIN)/python bench/convert_logs.py || s=1; \
	$(BIN)/python bench/grid_astar.py || s=1; $(BIN)/python bench/plan.py || s=1; $(BIN)/python bench/video.py || s=1; \
	$(BIN)/python bench/train.py || s=1; $(BIN)/python bench/render.py || s=1; \
	$(BIN)/python bench/grpo.py || s=1; $(BIN)/python bench/polygons.py || s=1; exit $$s

lint: setup  ## ruff
	$(BIN)/ruff check socnav_data pipelines cli tests bench

clean:  ## remove generated data (keeps .venv)
	rm -rf data
