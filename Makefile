# Workbench: set-up, tests and workflows. `make setup` then `make test`.
SHELL := /bin/bash
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.setup-stamp
export PIP_CONSTRAINT := $(CURDIR)/constraints.txt

.PHONY: single-object single-object-labels keypoint-crop-labels models-quick setup test test-fast test-costs lint bench clean system-deps labels scenes model-scenes recordings notebooks models keypoint-labels backprojection worksite worksite-priors worksite-box-quality mono3d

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
	@echo "compiling the sequence tracker (numba, cached on disk; about half a minute)"
	$(PY) -c "from workbench.fuse.sequence import compile_kernel; compile_kernel()"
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

# A scene folder's name says what it holds: RECIPE[_PRESET]_sSEED (no preset: default), such
# as reef_survey_s0, or harbour_train_s12 (the harbour's MultiBin training scenes: many
# objects, one view per second).
$(DATA)/scenes/%/scene.json: | setup
	$(VENV)/bin/workbench scenes $(DATA)/scenes/$*

# Each target that renders or trains says so, with its expected time, before it starts.
# (the scenes still to render: one bar over all their frames with an ETA, and each scene's)
missing_scenes = $(filter-out $(wildcard $(addsuffix /scene.json,$(1))),$(addsuffix /scene.json,$(1)))
ANNOUNCE_scenes = the default dataset's $(words $(SCENES)) scenes, $(words $(call missing_scenes,$(SCENES))) of them to render (about 2 minutes on 2 cores for all)
ANNOUNCE_labels = renders the default scenes still missing ($(words $(call missing_scenes,$(SCENES))) of $(words $(SCENES))) and labels them (about 2.5 minutes on 2 cores; unchanged scenes are skipped in seconds)
ANNOUNCE_models = the full model set, 8 trainings and $(words $(MODEL_SCENES)) scenes, rendered and trained when missing (about 3.5 hours on 2 cores; make models-quick gives a usable set in about 15 minutes)
ANNOUNCE_mono3d = harbour seed 5, camera only and with the lidar (about 5 minutes on 2 cores), with the full models, else the quick set (made first when missing: about 13 minutes)
ANNOUNCE_worksite = worksite seed 5, geometric and learned (about 1 minute on 2 cores), with the full models, else the quick set (made first when missing: about 13 minutes)
ANNOUNCED := announce-scenes announce-labels announce-models announce-mono3d announce-worksite
.PHONY: $(ANNOUNCED)
$(ANNOUNCED): announce-%:
	@echo "make $*: $(ANNOUNCE_$*)"

# One command for them all: one bar over every frame to render, with its ETA, above each scene's.
scenes: announce-scenes | setup
	$(VENV)/bin/workbench scenes $(SCENES)

# Scenes built only as a model's prerequisites are intermediate files to make, which deletes
# them after the build (leaving folders without scene.json); keep them.
.PRECIOUS: $(DATA)/scenes/%/scene.json

# EXECUTOR=ray runs the scenes as Ray tasks (a local Ray, or RAY_ADDRESS's cluster).
EXECUTOR ?= local
RAY_ADDRESS ?=
EXECUTOR_OPTIONS := --executor $(EXECUTOR) $(if $(RAY_ADDRESS),--ray-address $(RAY_ADDRESS))
labels: announce-labels scenes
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
# unseen for the docs' table. 24 epochs on one thread, beside its crop stage (below): about
# 40 minutes on a 2-core AVX-512 machine (16-19 frames/s), about 80 on an AVX2 one (8
# frames/s); its scenes and labels: about 8 minutes more.
KEYPOINT_TRAIN_SCENES := $(foreach s,$(shell seq 10 49),$(DATA)/scenes/indoor_rooms_train_s$(s))
KEYPOINT_EVAL_SCENES := $(DATA)/scenes/indoor_rooms_s2 $(DATA)/scenes/indoor_rooms_s3
keypoint-labels: $(addsuffix /scene.json,$(KEYPOINT_TRAIN_SCENES) $(KEYPOINT_EVAL_SCENES))
	@echo "labelling the keypoint network's $(words $(KEYPOINT_TRAIN_SCENES)) training rooms and 2 evaluation rooms (a few minutes)"
	$(VENV)/bin/workbench labels $(KEYPOINT_TRAIN_SCENES) $(KEYPOINT_EVAL_SCENES) --out $(DATA)/labels --workers 2 $(EXECUTOR_OPTIONS)

# The crop stage's training rooms: the forty above and eighty more of the `train` preset
# (seeds 10-129, 4,800 frames, 7,327 objects). A crop is one object: at the same number of
# steps (34 epochs of 7,327 crops, 100 of the forty rooms' 2,549) the stage is nearer on
# the validation room with more rooms (docs/results.md). Their scenes and labels: about 6
# minutes on 2 cores.
KEYPOINT_CROP_SCENES := $(foreach s,$(shell seq 10 129),$(DATA)/scenes/indoor_rooms_train_s$(s))
KEYPOINT_CROP_ONLY_SCENES := $(filter-out $(KEYPOINT_TRAIN_SCENES),$(KEYPOINT_CROP_SCENES))
keypoint-crop-labels: $(addsuffix /scene.json,$(KEYPOINT_CROP_ONLY_SCENES)) | keypoint-labels
	@echo "labelling the crop stage's $(words $(KEYPOINT_CROP_ONLY_SCENES)) further training rooms (a few minutes)"
	$(VENV)/bin/workbench labels $(KEYPOINT_CROP_ONLY_SCENES) --out $(DATA)/labels --workers 2 $(EXECUTOR_OPTIONS)

$(MODELS_DIR)/indoor_keypoints/manifest.json: | keypoint-labels
	@mkdir -p recordings
	@echo "training the keypoint network on 1,600 frames (24 epochs, one thread beside its crop stage: about 40 minutes with AVX-512, 80 with AVX2)"
	$(VENV)/bin/workbench train keypoints $(foreach s,$(shell seq 10 49),$(DATA)/labels/indoor_rooms_train_s$(s)) \
		--val $(DATA)/labels/indoor_rooms_default_s2 --out $(MODELS_DIR)/indoor_keypoints --epochs 24 --threads 1 \
		--record recordings/train_indoor_keypoints.rrd

# The localisation thesis' single-object setting (its SIXD-like renders of one sofa): forty
# scenes of the `single` preset (seeds 100-139, 40 frames each: one couch of known mesh in
# random views, colours and light) train the keypoint network at input scale 0.4 and its
# crop stage, seed 140 validates, seeds 141-149 stay unseen for the docs' tables. The
# crop stage starts from the keypoint network's backbone (configs/single/crops.json:
# init_backbone), so the two train one after the other (configs/single/*.json): the
# network about 23 minutes, the crop stage (192-pixel crops, 120 epochs) about 115, the
# scenes and labels about 5 more.
SINGLE_TRAIN_SCENES := $(foreach s,$(shell seq 100 139),$(DATA)/scenes/indoor_rooms_single_s$(s))
SINGLE_EVAL_SCENES := $(foreach s,$(shell seq 140 149),$(DATA)/scenes/indoor_rooms_single_s$(s))
SINGLE_TRAIN_LABELS := $(patsubst $(DATA)/scenes/%,$(DATA)/labels/%,$(SINGLE_TRAIN_SCENES))
single-object-labels: $(addsuffix /scene.json,$(SINGLE_TRAIN_SCENES) $(SINGLE_EVAL_SCENES))
	$(VENV)/bin/workbench labels $(SINGLE_TRAIN_SCENES) $(SINGLE_EVAL_SCENES) --out $(DATA)/labels --workers 2 $(EXECUTOR_OPTIONS)

$(MODELS_DIR)/single_keypoints/manifest.json: | single-object-labels
	$(VENV)/bin/workbench train keypoints $(SINGLE_TRAIN_LABELS) --val $(DATA)/labels/indoor_rooms_single_s140 \
		--out $(MODELS_DIR)/single_keypoints --config configs/single/keypoints.json

$(MODELS_DIR)/single_keypoint_crops/manifest.json: $(MODELS_DIR)/single_keypoints/manifest.json | single-object-labels
	$(VENV)/bin/workbench train keypoint-crops $(SINGLE_TRAIN_LABELS) --val $(DATA)/labels/indoor_rooms_single_s140 \
		--out $(MODELS_DIR)/single_keypoint_crops --config configs/single/crops.json

single-object:
	@echo "make single-object: the single-object setting's 50 scenes and labels, then its keypoint network and its crop stage (about 2.5 hours on 2 cores)"
	$(MAKE) single-object-labels
	$(MAKE) $(MODELS_DIR)/single_keypoint_crops/manifest.json

# The keypoint network's crop stage (BB8's second stage) on the 120 rooms' labels above:
# 34 epochs on one thread (configs/keypoint_crops.json), trained beside the network, which
# it needs only to be validated after (workbench pair-crops: the classes it refines there
# and the localisation's gate). Side by side the two stages take the network's time: 42
# minutes on a 2-core AVX-512 machine, about 80 on an AVX2 one (one after the other, on
# two threads each: about 100 there). Its training windows move by up to 8 % of the
# object's extent and scale by +-15 % (the default's 15 % and 25 % are for a first stage
# further off): chosen on the validation room.
# Its windows are 1.25 times the extent (the default 1.5) and its last pass also reads the
# windows of chairs, couches, beds and cabinets mirrored: chosen on five validation rooms.
$(MODELS_DIR)/indoor_keypoint_crops/manifest.json: | keypoint-crop-labels
	@echo "training the keypoint network and its crop stage side by side, one thread each (about 40 minutes on 2 cores with AVX-512, 80 with AVX2)"
	@$(MAKE) --no-print-directory -f $(firstword $(MAKEFILE_LIST)) $(MODELS_DIR)/indoor_keypoints/manifest.json & first=$$!; \
	$(VENV)/bin/workbench train keypoint-crops $(patsubst $(DATA)/scenes/%,$(DATA)/labels/%,$(KEYPOINT_CROP_SCENES)) \
		--val $(DATA)/labels/indoor_rooms_default_s2 --out $(MODELS_DIR)/indoor_keypoint_crops --config configs/keypoint_crops.json ; \
	crops=$$?; wait $$first && exit $$crops
	$(VENV)/bin/workbench pair-crops $(MODELS_DIR)/indoor_keypoint_crops --first-stage $(MODELS_DIR)/indoor_keypoints --threads 2

# Every scene the full set trains or validates on, rendered first under one bar.
MODEL_SCENES = $(sort $(foreach r,reef_survey indoor_rooms worksite_rgbd harbour,$(TRAIN_$(r)) $(VAL_$(r))) \
	$(KEYPOINT_CROP_SCENES) $(KEYPOINT_EVAL_SCENES) $(MULTIBIN_SCENES) $(DATA)/scenes/harbour_s4 \
	$(REFINE3D_SCENES) $(REFINE3D_VAL))
model-scenes: | setup
	$(VENV)/bin/workbench scenes $(MODEL_SCENES)

models: announce-models model-scenes $(MODELS_DIR)/indoor_rooms/manifest.json $(MODELS_DIR)/reef_survey/manifest.json \
	$(MODELS_DIR)/worksite_rgbd/manifest.json $(MODELS_DIR)/indoor_keypoint_crops/manifest.json \
	$(MODELS_DIR)/indoor_keypoints/manifest.json \
	$(MODELS_DIR)/worksite_refine3d/manifest.json $(MODELS_DIR)/harbour/manifest.json \
	$(MODELS_DIR)/harbour_multibin/manifest.json

# The quick model set: every learned workflow usable in about 13 minutes on 2 cores (fresh
# clone, scenes included), each model trained with one thread, in two streams (below). The
# configs are configs/quick/*.json; docs/workflows/training.md states what each reaches.
# `make worksite`, `make mono3d` and the notebooks fall back to models/quick/ when the full
# model is absent.
QUICK := $(MODELS_DIR)/quick
model_of = $(if $(wildcard $(MODELS_DIR)/$(1)/manifest.json),$(MODELS_DIR)/$(1),$(QUICK)/$(1))
QUICK_MODELS = $(QUICK_STREAM_A) $(QUICK_STREAM_B)
QUICK_HARBOUR_TRAIN := $(foreach s,10 11 12 13 14 15 16 17,$(DATA)/scenes/harbour_train_s$(s))
# The keypoint network: two default rooms and ten `train` rooms (700 frames) at a small input
# scale, validated on the default room of seed 2.
QUICK_KEYPOINT_TRAIN := $(foreach s,0 1,$(DATA)/labels/indoor_rooms_default_s$(s)) \
	$(foreach s,$(shell seq 10 19),$(DATA)/labels/indoor_rooms_train_s$(s))
QUICK_KEYPOINT_VAL := $(DATA)/labels/indoor_rooms_default_s2

# Two streams side by side, each in order (a scene renders on both cores, a training runs on
# one): the keypoint network, then the reef's detector; the harbour's and the worksite's.
QUICK_STREAM_A := $(QUICK)/indoor_keypoints $(QUICK)/reef_survey
QUICK_STREAM_B := $(QUICK)/harbour $(QUICK)/harbour_multibin $(QUICK)/worksite_rgbd $(QUICK)/worksite_refine3d
QUICK_SCENES := $(foreach s,0 1,$(DATA)/scenes/reef_survey_s$(s)) $(foreach s,0 1 2,$(DATA)/scenes/indoor_rooms_s$(s)) \
	$(foreach s,$(shell seq 10 19),$(DATA)/scenes/indoor_rooms_train_s$(s)) $(DATA)/scenes/harbour_s0 $(DATA)/scenes/harbour_s3 \
	$(QUICK_HARBOUR_TRAIN) $(foreach s,0 1 2,$(DATA)/scenes/worksite_rgbd_s$(s))
models-quick: | setup
	@echo "make models-quick: 6 small models in two streams, $(words $(call missing_scenes,$(QUICK_SCENES))) of their $(words $(QUICK_SCENES)) scenes to render first (about 13 minutes on 2 cores in all)"
	@$(MAKE) --no-print-directory $(addsuffix /manifest.json,$(QUICK_STREAM_A)) & a=$$!; \
	$(MAKE) --no-print-directory $(addsuffix /manifest.json,$(QUICK_STREAM_B)); b=$$?; \
	wait $$a && exit $$b
	@for m in $(QUICK_MODELS); do $(VENV)/bin/workbench info $$m; echo; done

$(QUICK)/reef_survey/manifest.json: $(addsuffix /scene.json,$(DATA)/scenes/reef_survey_s0 $(DATA)/scenes/reef_survey_s1) | setup
	$(VENV)/bin/workbench train detector $(DATA)/scenes/reef_survey_s0 --val $(DATA)/scenes/reef_survey_s1 \
		--out $(QUICK)/reef_survey --config configs/quick/detector_reef_survey.json --quiet

$(QUICK)/harbour/manifest.json: $(addsuffix /scene.json,$(DATA)/scenes/harbour_s0 $(wordlist 1,4,$(QUICK_HARBOUR_TRAIN)) $(DATA)/scenes/harbour_s3) | setup
	$(VENV)/bin/workbench train detector $(DATA)/scenes/harbour_s0 $(wordlist 1,4,$(QUICK_HARBOUR_TRAIN)) \
		--val $(DATA)/scenes/harbour_s3 --out $(QUICK)/harbour --config configs/quick/detector_harbour.json --quiet

$(QUICK)/harbour_multibin/manifest.json: $(addsuffix /scene.json,$(QUICK_HARBOUR_TRAIN) $(DATA)/scenes/harbour_s3) | setup
	$(VENV)/bin/workbench train multibin $(QUICK_HARBOUR_TRAIN) --val $(DATA)/scenes/harbour_s3 \
		--out $(QUICK)/harbour_multibin --config configs/quick/multibin.json --quiet

$(QUICK)/worksite_rgbd/manifest.json: $(addsuffix /scene.json,$(DATA)/scenes/worksite_rgbd_s0 $(DATA)/scenes/worksite_rgbd_s1) | setup
	$(VENV)/bin/workbench train detector $(DATA)/scenes/worksite_rgbd_s0 --val $(DATA)/scenes/worksite_rgbd_s1 \
		--out $(QUICK)/worksite_rgbd --config configs/quick/detector_worksite_rgbd.json --quiet

$(QUICK)/worksite_refine3d/manifest.json: $(addsuffix /scene.json,$(DATA)/scenes/worksite_rgbd_s1 $(DATA)/scenes/worksite_rgbd_s2) | setup
	$(VENV)/bin/workbench train refine3d $(DATA)/scenes/worksite_rgbd_s1 --val $(DATA)/scenes/worksite_rgbd_s2 \
		--out $(QUICK)/worksite_refine3d --config configs/quick/refine3d.json --quiet

$(DATA)/labels/indoor_rooms_default_s%/manifest.json: $(DATA)/scenes/indoor_rooms_s%/scene.json | setup
	$(VENV)/bin/workbench labels $(DATA)/scenes/indoor_rooms_s$* --out $(DATA)/labels --quiet
$(DATA)/labels/indoor_rooms_train_s%/manifest.json: $(DATA)/scenes/indoor_rooms_train_s%/scene.json | setup
	$(VENV)/bin/workbench labels $(DATA)/scenes/indoor_rooms_train_s$* --out $(DATA)/labels --quiet

$(QUICK)/indoor_keypoints/manifest.json: $(addsuffix /manifest.json,$(QUICK_KEYPOINT_TRAIN) $(QUICK_KEYPOINT_VAL)) | setup
	$(VENV)/bin/workbench train keypoints $(QUICK_KEYPOINT_TRAIN) --val $(QUICK_KEYPOINT_VAL) \
		--out $(QUICK)/indoor_keypoints --config configs/quick/keypoints.json --quiet

# MultiBin of the ship thesis: crops of the fully visible objects in 32 harbour training
# scenes (seeds 10-41), validated on harbour seed 4; seed 5 stays unseen for the README's
# table. About 10 minutes on 2 cores.
MULTIBIN_SCENES := $(foreach s,$(shell seq 10 41),$(DATA)/scenes/harbour_train_s$(s))
$(MODELS_DIR)/harbour_multibin/manifest.json: $(addsuffix /scene.json,$(MULTIBIN_SCENES) $(DATA)/scenes/harbour_s4) | setup
	@mkdir -p recordings
	$(VENV)/bin/workbench train multibin $(MULTIBIN_SCENES) --val $(DATA)/scenes/harbour_s4 \
		--out $(MODELS_DIR)/harbour_multibin --epochs 30 --record recordings/train_harbour_multibin.rrd

# The ship thesis end to end on an unseen harbour sequence (seed 5): the trained detector,
# MultiBin, the translation, and the fusion, camera only and with the lidar. The full models
# when `make models` made them, else the quick set (trained first when absent: minutes).
MONO3D_DETECTOR = $(call model_of,harbour)
MONO3D_MULTIBIN = $(call model_of,harbour_multibin)
mono3d: announce-mono3d $$(MONO3D_DETECTOR)/manifest.json $$(MONO3D_MULTIBIN)/manifest.json $(DATA)/scenes/harbour_s5/scene.json
	@mkdir -p recordings
	@echo "make mono3d: detector $(MONO3D_DETECTOR), MultiBin $(MONO3D_MULTIBIN)"
	$(VENV)/bin/workbench mono3d $(DATA)/scenes/harbour_s5 --detector $(MONO3D_DETECTOR) \
		--multibin $(MONO3D_MULTIBIN) --out $(DATA)/mono3d/harbour_s5_camera
	$(VENV)/bin/workbench mono3d $(DATA)/scenes/harbour_s5 --detector $(MONO3D_DETECTOR) \
		--multibin $(MONO3D_MULTIBIN) --lidar --out $(DATA)/mono3d/harbour_s5_lidar \
		--record recordings/mono3d_harbour_s5.rrd --record-frame-step 2

# The worksite's training sequences (seeds 1-3, 6, 7) of the size priors and the box quality;
# seeds 0 and 5 stay unseen for the README's tables.
REFINE_SEEDS := 1 2 3 6 7
REFINE_SCENES := $(foreach s,$(REFINE_SEEDS),$(DATA)/scenes/worksite_rgbd_s$(s))
# The learned 3D refinement of the worksite paper: carved anchors of 21 worksite sequences
# (those five and seeds 8-23), validated on seeds 4, 24 and 25, where each validation also
# chooses the parts of the correction each class gets. About 45 minutes on one core beside
# another training; its sequences are rendered first, about 45 s each.
REFINE3D_SCENES := $(REFINE_SCENES) $(foreach s,$(shell seq 8 23),$(DATA)/scenes/worksite_rgbd_s$(s))
REFINE3D_VAL := $(foreach s,4 24 25,$(DATA)/scenes/worksite_rgbd_s$(s))
$(MODELS_DIR)/worksite_refine3d/manifest.json: $(addsuffix /scene.json,$(REFINE3D_SCENES) $(REFINE3D_VAL)) | setup
	@mkdir -p recordings
	$(VENV)/bin/workbench train refine3d $(REFINE3D_SCENES) --val $(REFINE3D_VAL) \
		--out $(MODELS_DIR)/worksite_refine3d --epochs 30 --record recordings/train_worksite_refine3d.rrd

# Class size priors of the geometric lifting, from the truth of the refinement's training sequences.
$(DATA)/worksite_priors.json: $(addsuffix /scene.json,$(REFINE_SCENES)) | setup
	$(VENV)/bin/workbench priors $(REFINE_SCENES) --out $@
worksite-priors: $(DATA)/worksite_priors.json

# The learned box quality of the geometric lifting: fitted on the same five sequences'
# lifted boxes, its regularisation chosen on seed 4 (about 2 minutes on 2 cores).
$(DATA)/worksite_box_quality.json: $(DATA)/worksite_priors.json $(addsuffix /scene.json,$(REFINE_SCENES) $(DATA)/scenes/worksite_rgbd_s4) | setup
	$(VENV)/bin/workbench box-quality $(REFINE_SCENES) --val $(DATA)/scenes/worksite_rgbd_s4 --priors $(DATA)/worksite_priors.json --out $@
worksite-box-quality: $(DATA)/worksite_box_quality.json

# The worksite system end to end on an unseen sequence (seed 5) with the trained detector:
# first the geometric lifting with the size priors, then the learned refinement; tracking and
# the model update in both; the learned run's recording for review. The full models when
# `make models` made them, else the quick set (trained first when absent: minutes), whose
# priors come from its own two sequences.
WORKSITE_DETECTOR = $(call model_of,worksite_rgbd)
WORKSITE_REFINE = $(call model_of,worksite_refine3d)
WORKSITE_PRIORS = $(if $(filter $(QUICK)/%,$(WORKSITE_REFINE)),$(DATA)/worksite_priors_quick.json,$(DATA)/worksite_priors.json)
$(DATA)/worksite_priors_quick.json: $(addsuffix /scene.json,$(DATA)/scenes/worksite_rgbd_s0 $(DATA)/scenes/worksite_rgbd_s1) | setup
	$(VENV)/bin/workbench priors $(DATA)/scenes/worksite_rgbd_s0 $(DATA)/scenes/worksite_rgbd_s1 --out $@
worksite: announce-worksite $$(WORKSITE_DETECTOR)/manifest.json $$(WORKSITE_REFINE)/manifest.json $(DATA)/scenes/worksite_rgbd_s5/scene.json $$(WORKSITE_PRIORS)
	@mkdir -p recordings
	@echo "make worksite: detector $(WORKSITE_DETECTOR), refinement $(WORKSITE_REFINE), priors $(WORKSITE_PRIORS)"
	$(VENV)/bin/workbench worksite $(DATA)/scenes/worksite_rgbd_s5 --model $(WORKSITE_DETECTOR) \
		--priors $(WORKSITE_PRIORS) --out $(DATA)/worksite/worksite_rgbd_s5_geometric
	$(VENV)/bin/workbench worksite $(DATA)/scenes/worksite_rgbd_s5 --model $(WORKSITE_DETECTOR) \
		--refine $(WORKSITE_REFINE) --out $(DATA)/worksite/worksite_rgbd_s5 \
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
