# Workbench: set-up, tests and workflows. `make setup` then `make test`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.setup-stamp
export PIP_CONSTRAINT := $(CURDIR)/constraints.txt

.PHONY: setup test test-fast test-costs lint bench clean system-deps labels scenes recordings notebooks models keypoint-labels backprojection worksite worksite-priors mono3d

setup: system-deps $(STAMP)

# open3d 0.20 needs libusb-1.0 to import; the notebook browser test drives Debian's
# chromium. Each is installed only when missing, so a second run changes nothing.
system-deps:
	@missing=""; \
	ldconfig -p | grep -q 'libusb-1.0.so.0' || missing="$$missing libusb-1.0-0"; \
	command -v chromium >/dev/null || missing="$$missing chromium"; \
	if [ -n "$$missing" ]; then \
		echo "installing system packages:$$missing"; \
		SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
		$$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq $$missing >/dev/null; \
	fi

$(STAMP): pyproject.toml constraints.txt
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -c constraints.txt torch==2.13.0
	$(PIP) install -q -c constraints.txt -e '.[dev,ray]'
	$(VENV)/bin/rerun analytics disable >/dev/null 2>&1 || true
	@touch $(STAMP)

# Tests keep caches out of $$HOME and embed the rerun viewer offline.
TEST_ENV := XDG_CACHE_HOME=$(CURDIR)/.pytest_cache/xdg/cache XDG_CONFIG_HOME=$(CURDIR)/.pytest_cache/xdg/config \
	XDG_DATA_HOME=$(CURDIR)/.pytest_cache/xdg/data RERUN_NOTEBOOK_ASSET=inline

# The test files run on both cores (pytest-xdist): each file on one worker, so its
# module fixtures are built once.
TEST_WORKERS ?= 2
test: setup
	$(TEST_ENV) $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-fast: setup
	$(TEST_ENV) $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile -m "not slow"

# The whole suite, then each test file's measured cost against the cost its docstring
# states (tests/costs.py); COST_OPTIONS=--write states the measured ones.
COSTS_REPORT := .pytest_cache/costs.xml
COST_OPTIONS ?=
test-costs: setup
	$(TEST_ENV) $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile --junitxml=$(COSTS_REPORT)
	$(PY) -m tests.costs $(COSTS_REPORT) $(COST_OPTIONS)

lint: setup
	$(VENV)/bin/ruff check workbench tests data_recipes benchmarks
	$(VENV)/bin/ruff format --check workbench tests data_recipes benchmarks

# The default dataset: the recipe scenes (generated once per seed) and their labels.
DATA ?= data
SCENES := $(DATA)/scenes/indoor_rooms_s0 $(DATA)/scenes/indoor_rooms_s1 $(DATA)/scenes/indoor_rooms_s2 \
	$(DATA)/scenes/reef_survey_s0 $(DATA)/scenes/worksite_rgbd_s0

$(DATA)/scenes/%/scene.json: | setup
	@name=$*; recipe=$${name%_s*}; seed=$${name##*_s}; \
	echo "generating $$name (recipe $$recipe, seed $$seed)"; \
	$(VENV)/bin/workbench recipe $$recipe --preset default --seed $$seed --out $(DATA)/scenes/$$name

# The harbour's MultiBin training scenes: many objects, one view per second.
$(DATA)/scenes/harbour_train_s%/scene.json: | setup
	$(VENV)/bin/workbench recipe harbour --preset train --seed $* --out $(DATA)/scenes/harbour_train_s$*

scenes: $(addsuffix /scene.json,$(SCENES))

# Scenes built only as a model's prerequisites are intermediate files to make, which deletes
# them after the build (leaving folders without scene.json); keep them.
.PRECIOUS: $(DATA)/scenes/%/scene.json $(DATA)/scenes/harbour_train_s%/scene.json

# EXECUTOR=ray runs the scenes as Ray tasks (a local Ray, or RAY_ADDRESS's cluster).
EXECUTOR ?= local
RAY_ADDRESS ?=
EXECUTOR_OPTIONS := --executor $(EXECUTOR) $(if $(RAY_ADDRESS),--ray-address $(RAY_ADDRESS))
labels: scenes
	$(VENV)/bin/workbench labels $(SCENES) --out $(DATA)/labels --workers 2 $(EXECUTOR_OPTIONS)

# The default back-projection: the reef's oracle detections lifted onto its mesh (casting in
# tasks of 32 frames on two workers; EXECUTOR=ray as for labels).
backprojection: scenes
	$(VENV)/bin/workbench backproject $(DATA)/scenes/reef_survey_s0 --oracle default \
		--out $(DATA)/backprojection/reef_survey_s0 --workers 2 $(EXECUTOR_OPTIONS)

# The default detectors, one per recipe: trained on two seeds (one for the worksite), the
# validation split is another seed (reported per epoch, never used to pick weights).
# About 15, 13, 12 and 10 minutes on 2 cores (the harbour's on eleven scenes: three sequences and
# eight MultiBin training scenes); each writes models/<recipe>/ and its training
# recording. A second run retrains only a model whose folder is missing.
MODELS_DIR ?= models
EPOCHS_reef_survey := 15
EPOCHS_indoor_rooms := 40
EPOCHS_worksite_rgbd := 30
EPOCHS_harbour := 30
TRAIN_reef_survey := $(DATA)/scenes/reef_survey_s0 $(DATA)/scenes/reef_survey_s1
VAL_reef_survey := $(DATA)/scenes/reef_survey_s2
TRAIN_indoor_rooms := $(DATA)/scenes/indoor_rooms_s0 $(DATA)/scenes/indoor_rooms_s1
VAL_indoor_rooms := $(DATA)/scenes/indoor_rooms_s2
TRAIN_worksite_rgbd := $(DATA)/scenes/worksite_rgbd_s0
VAL_worksite_rgbd := $(DATA)/scenes/worksite_rgbd_s1
TRAIN_harbour := $(DATA)/scenes/harbour_s0 $(DATA)/scenes/harbour_s1 $(DATA)/scenes/harbour_s2 \
	$(foreach s,10 11 12 13 14 15 16 17,$(DATA)/scenes/harbour_train_s$(s))
VAL_harbour := $(DATA)/scenes/harbour_s3

.SECONDEXPANSION:
$(MODELS_DIR)/%/manifest.json: $$(addsuffix /scene.json,$$(TRAIN_$$*) $$(VAL_$$*)) | setup
	@mkdir -p recordings
	$(VENV)/bin/workbench train detector $(TRAIN_$*) --val $(VAL_$*) --out $(MODELS_DIR)/$* \
		--epochs $(EPOCHS_$*) --record recordings/train_$*.rrd

# The default keypoint network (the localisation thesis): the label datasets of forty indoor
# rooms of the `train` preset (seeds 10-49, 40 frames each: new rooms show new objects, a
# room's loop shows the same ten), validated on the default room of seed 2; seed 3 stays
# unseen for the docs' table. About 30 minutes on 2 cores (its scenes and labels: about 8 more).
KEYPOINT_TRAIN_SCENES := $(foreach s,$(shell seq 10 49),$(DATA)/scenes/indoor_rooms_train_s$(s))
KEYPOINT_EVAL_SCENES := $(DATA)/scenes/indoor_rooms_s2 $(DATA)/scenes/indoor_rooms_s3
$(DATA)/scenes/indoor_rooms_train_s%/scene.json: | setup
	$(VENV)/bin/workbench recipe indoor_rooms --preset train --seed $* --out $(DATA)/scenes/indoor_rooms_train_s$* --quiet
.PRECIOUS: $(DATA)/scenes/indoor_rooms_train_s%/scene.json
keypoint-labels: $(addsuffix /scene.json,$(KEYPOINT_TRAIN_SCENES) $(KEYPOINT_EVAL_SCENES))
	@echo "labelling the keypoint network's $(words $(KEYPOINT_TRAIN_SCENES)) training rooms and 2 evaluation rooms (a few minutes)"
	$(VENV)/bin/workbench labels $(KEYPOINT_TRAIN_SCENES) $(KEYPOINT_EVAL_SCENES) --out $(DATA)/labels --workers 2 $(EXECUTOR_OPTIONS)

$(MODELS_DIR)/indoor_keypoints/manifest.json: | keypoint-labels
	@mkdir -p recordings
	@echo "training the keypoint network on 1,600 frames (about 30 minutes on 2 cores)"
	$(VENV)/bin/workbench train keypoints $(foreach s,$(shell seq 10 49),$(DATA)/labels/indoor_rooms_train_s$(s)) \
		--val $(DATA)/labels/indoor_rooms_default_s2 --out $(MODELS_DIR)/indoor_keypoints --epochs 24 \
		--record recordings/train_indoor_keypoints.rrd

models: $(MODELS_DIR)/indoor_rooms/manifest.json $(MODELS_DIR)/reef_survey/manifest.json \
	$(MODELS_DIR)/worksite_rgbd/manifest.json $(MODELS_DIR)/indoor_keypoints/manifest.json \
	$(MODELS_DIR)/worksite_refine3d/manifest.json $(MODELS_DIR)/harbour/manifest.json \
	$(MODELS_DIR)/harbour_multibin/manifest.json

# MultiBin of the ship thesis: crops of the fully visible objects in 32 harbour training
# scenes (seeds 10-41), validated on harbour seed 4; seed 5 stays unseen for the README's
# table. About 10 minutes on 2 cores.
MULTIBIN_SCENES := $(foreach s,$(shell seq 10 41),$(DATA)/scenes/harbour_train_s$(s))
$(MODELS_DIR)/harbour_multibin/manifest.json: $(addsuffix /scene.json,$(MULTIBIN_SCENES) $(DATA)/scenes/harbour_s4) | setup
	@mkdir -p recordings
	$(VENV)/bin/workbench train multibin $(MULTIBIN_SCENES) --val $(DATA)/scenes/harbour_s4 \
		--out $(MODELS_DIR)/harbour_multibin --epochs 30 --record recordings/train_harbour_multibin.rrd

# The ship thesis end to end on an unseen harbour sequence (seed 5): the trained detector,
# MultiBin, the translation, and the fusion, camera only and with the lidar.
mono3d: $(MODELS_DIR)/harbour/manifest.json $(MODELS_DIR)/harbour_multibin/manifest.json $(DATA)/scenes/harbour_s5/scene.json
	@mkdir -p recordings
	$(VENV)/bin/workbench mono3d $(DATA)/scenes/harbour_s5 --detector $(MODELS_DIR)/harbour \
		--multibin $(MODELS_DIR)/harbour_multibin --out $(DATA)/mono3d/harbour_s5_camera
	$(VENV)/bin/workbench mono3d $(DATA)/scenes/harbour_s5 --detector $(MODELS_DIR)/harbour \
		--multibin $(MODELS_DIR)/harbour_multibin --lidar --out $(DATA)/mono3d/harbour_s5_lidar \
		--record recordings/mono3d_harbour_s5.rrd --record-frame-step 2

# The learned 3D refinement of the worksite paper: carved anchors of five worksite sequences
# (seeds 1-3, 6, 7), validated on seed 4; seeds 0 and 5 stay unseen for the README's tables.
# About 35 minutes on one core.
REFINE_SEEDS := 1 2 3 6 7
REFINE_SCENES := $(foreach s,$(REFINE_SEEDS),$(DATA)/scenes/worksite_rgbd_s$(s))
$(MODELS_DIR)/worksite_refine3d/manifest.json: $(addsuffix /scene.json,$(REFINE_SCENES) $(DATA)/scenes/worksite_rgbd_s4) | setup
	@mkdir -p recordings
	$(VENV)/bin/workbench train refine3d $(REFINE_SCENES) --val $(DATA)/scenes/worksite_rgbd_s4 \
		--out $(MODELS_DIR)/worksite_refine3d --epochs 30 --record recordings/train_worksite_refine3d.rrd

# Class size priors of the geometric lifting, from the truth of the refinement's training sequences.
$(DATA)/worksite_priors.json: $(addsuffix /scene.json,$(REFINE_SCENES)) | setup
	$(VENV)/bin/workbench priors $(REFINE_SCENES) --out $@
worksite-priors: $(DATA)/worksite_priors.json

# The worksite system end to end on an unseen sequence (seed 5) with the trained detector:
# first the geometric lifting with the size priors, then the learned refinement; tracking and
# the model update in both; the learned run's recording for review.
worksite: $(MODELS_DIR)/worksite_rgbd/manifest.json $(MODELS_DIR)/worksite_refine3d/manifest.json $(DATA)/scenes/worksite_rgbd_s5/scene.json $(DATA)/worksite_priors.json
	@mkdir -p recordings
	$(VENV)/bin/workbench worksite $(DATA)/scenes/worksite_rgbd_s5 --model $(MODELS_DIR)/worksite_rgbd \
		--priors $(DATA)/worksite_priors.json --out $(DATA)/worksite/worksite_rgbd_s5_geometric
	$(VENV)/bin/workbench worksite $(DATA)/scenes/worksite_rgbd_s5 --model $(MODELS_DIR)/worksite_rgbd \
		--refine $(MODELS_DIR)/worksite_refine3d --out $(DATA)/worksite/worksite_rgbd_s5 \
		--record recordings/worksite_rgbd_s5.rrd --record-frame-step 2

# Review recordings of the default dataset: the labels of every scene and a back-projection
# of the reef (every 3rd frame, colour as JPEG: about 35 MB in all).
recordings: labels
	@mkdir -p recordings
	$(VENV)/bin/workbench labels $(SCENES) --out $(DATA)/labels --record recordings/labels.rrd --record-frame-step 3
	$(VENV)/bin/workbench backproject $(DATA)/scenes/reef_survey_s0 --oracle default \
		--out $(DATA)/backprojection/reef_survey_s0 --record recordings/backprojection_reef_survey_s0.rrd --record-frame-step 3
	$(VENV)/bin/workbench worksite $(DATA)/scenes/worksite_rgbd_s0 --oracle default \
		--out $(DATA)/worksite/worksite_rgbd_s0 --record recordings/worksite_rgbd_s0.rrd --record-frame-step 3
	@du -ch recordings/labels-*.rrd recordings/backprojection_*.rrd recordings/worksite_*.rrd | tail -1
	@echo "open one with: .venv/bin/rerun recordings/<file>.rrd"

notebooks: setup
	$(VENV)/bin/marimo edit notebooks/

bench: setup
	@for f in benchmarks/bench_*.py; do echo "== $$f"; $(PY) $$f || exit 1; done
	@echo "== benchmarks/labels_vs_truth.py"; $(PY) benchmarks/labels_vs_truth.py

clean:
	rm -rf $(VENV) .pytest_cache build *.egg-info
