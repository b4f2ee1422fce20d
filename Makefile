# drl_maca: two commands on a fresh clone --  `make demo` (main job) and `make test` (tests).
# Both build the Python virtual environment .venv first when it is missing or out of date.
# Linux x86_64, Python 3.11 (the PyPI ROS 2 Jazzy wheels are cp311); no GPU needed.

SHELL := /bin/bash
.DEFAULT_GOAL := help

# Interpreter used to create .venv (only then); must be Python 3.11.
PYTHON ?= $(shell command -v python3.11 2>/dev/null || echo python3)
VENV := $(CURDIR)/.venv
VPY := $(VENV)/bin/python
# Re-run the installs when one of these changes (stamp lives inside .venv, so a deleted venv
# is rebuilt from scratch).
STAMP := $(VENV)/.drl_maca-installed
STAMP_DEPS := requirements.txt requirements-nodeps.txt setup.py setup.cfg package.xml

# Extra arguments for pytest, e.g. make test PYTEST_ARGS="test/test_package.py -x".
PYTEST_ARGS ?= test

# ---- environment of every recipe -------------------------------------------------------
# The ROS 2 wheels install their ament index into <venv>/share/ament_index but do not set
# AMENT_PREFIX_PATH, which ament_index_python (ros2 run, launch, get_package_share_directory)
# needs. LD_LIBRARY_PATH is set by the wheels' start-up hook (ros_wheels_bootstrapper.pth
# re-executes the venv's python), so always run the venv's python / scripts.
export AMENT_PREFIX_PATH := $(VENV)
export RMW_IMPLEMENTATION := rmw_fastrtps_cpp
# UDP only: Fast DDS shared-memory transport fails in containers without a usable /dev/shm;
# 4 MiB socket buffers (capped by net.core.rmem_max): see FASTDDS_TRANSPORTS in drl_maca/ros.
export FASTDDS_BUILTIN_TRANSPORTS := UDPv4?sockets_size=4194304
export PYTHONUNBUFFERED := 1
# A DDS domain of our own per make run (0..101) so parallel runs do not see each other's nodes.
ifeq ($(origin ROS_DOMAIN_ID),undefined)
ROS_DOMAIN_ID := $(shell echo $$(( $$$$ % 102 )))
endif
export ROS_DOMAIN_ID
# A sourced system ROS (/opt/ros/..., another Python) must not leak into the venv.
ifdef ROS_DISTRO
$(info note: ROS_DISTRO=$(ROS_DISTRO) is sourced in this shell; make uses the venv's ROS wheels and ignores PYTHONPATH/LD_LIBRARY_PATH)
unexport PYTHONPATH LD_LIBRARY_PATH CMAKE_PREFIX_PATH COLCON_PREFIX_PATH
endif

.PHONY: help venv test demo bench reproduce reproduce-stage1 reproduce-direct reproduce-crowd reproduce-corridor reproduce-distill reproduce-direct-distill reproduce-pace reproduce-direct-pace clean distclean

help:
	@echo "make demo    run the demo (creates .venv on first use)"
	@echo "make test    run the test suite (creates .venv on first use)"
	@echo "make venv    create/update .venv from requirements*.txt and install drl_maca (editable)"
	@echo "make bench   simulator benchmark: drl-maca bench sim --robots 58 --json"
	@echo "make reproduce  train stage 1 then stage 2 from scratch into runs/ (the ninth release, models/stage2_ninth)"
	@echo "make reproduce-direct  the 2-hour recipe of models/stage2_direct (stage 1, one run, two steps)"
	@echo "make reproduce-crowd  models/stage2_tenth: both recipes above, then the ninth taught by stage2_direct"
	@echo "make reproduce-corridor  models/stage2_eleventh: the tenth taught the planner's corridor passes (CORRIDOR_FROM=models/stage2_tenth: from the shipped tenth, ~32 min)"
	@echo "make reproduce-distill  models/stage2_seventeenth: the eleventh with the safety shield folded in, six rounds (DISTILL_FROM=models/stage2_eleventh: from the shipped eleventh, ~60-80 min)"
	@echo "make reproduce-direct-distill  models/stage2_direct_distilled: the 2-hour model with the shield folded in, three bf16 rounds (DIRECT_DISTILL_FROM=models/stage2_direct: from the shipped 2-hour model, ~11 min)"
	@echo "make reproduce-pace  the default models/stage2: the seventeenth distilled in eight more rounds, four with NH-ORCA's speed where robots meet, four settling (round 2: models/stage2_eighteenth, round 4: models/stage2_nineteenth; PACE_FROM=models/stage2_seventeenth: from the shipped seventeenth, ~35 min)"
	@echo "make reproduce-direct-pace  models/stage2_direct_paced: the 2-hour model distilled, one round with NH-ORCA's speed where robots meet and three short settling rounds (DIRECT_PACE_FROM=models/stage2_direct_distilled: from the shipped copy, ~15 min; 5 min with the pace round made)"
	@echo "make clean   remove build outputs (build/ install/ log/ out/ caches); keeps .venv"
	@echo "make distclean  clean and also remove .venv"

venv: $(STAMP)

$(STAMP): $(STAMP_DEPS)
	@if [ ! -x "$(VPY)" ]; then \
	  "$(PYTHON)" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { \
	    echo "error: $(PYTHON) is not Python 3.11; run make PYTHON=/path/to/python3.11" >&2; exit 1; }; \
	  echo "creating $(VENV) with $(PYTHON)"; \
	  "$(PYTHON)" -m venv "$(VENV)"; \
	fi
	@"$(VPY)" -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' || { \
	  echo "error: $(VENV) is not a Python 3.11 venv; remove it (make distclean) and retry" >&2; exit 1; }
	"$(VPY)" -m pip install -r requirements.txt
	"$(VPY)" -m pip install --no-deps -r requirements-nodeps.txt
	"$(VPY)" -m pip install --no-deps --no-build-isolation -e .
	"$(VPY)" -c 'import rclpy, drl_maca; print("venv ready: drl_maca", drl_maca.__version__)'
	@touch "$@"

test: $(STAMP)
	"$(VPY)" -m pytest $(PYTEST_ARGS)

demo: $(STAMP)
	"$(VENV)/bin/drl-maca" demo

bench: $(STAMP)
	"$(VENV)/bin/drl-maca" bench sim --robots 58 --json

# The ninth release's recipe (models/stage2_ninth, the default models/stage2 until session 31;
# the tenth, `reproduce-crowd` below, starts from it): stage 1 from scratch, stage 2 from stage
# 1's model, then eight continuations of stage 2 (the pre-activation margin; half the step; the
# "circles" mix, from the shipped copy of 2c as the third release was made; half the step
# again; the "circles_arrival" mix, from the shipped copy of 2e; the speed gain with an anchor,
# from the shipped fifth release; the merge scenarios added with four times the step, from the
# shipped sixth release; half the noise and the imitation of the safety shield, from the
# shipped seventh release) (README, "The shipped models"). The fifth release is the fourth's
# policy with its laser moved from 0.08 m to 0.04 m ahead of the centre (--laser-offset 0.04;
# docs/experiments.md, "Session 11"); the sixth is 2x ("Session 15"), the seventh is 2y
# ("Session 18"), the ninth (models/stage2_ninth) is 2zt ("Session 21"), run from the shipped
# seventh (the eighth release, 2z, was its sibling with config/ppo_fast_stage2z.yaml, "Session
# 20"). Resumable: re-running continues every run from its checkpoint. The deployable copies
# land in runs/shipped/ (copy them to models/ to ship them).
STAGE1_ITERATIONS ?= 450
STAGE2_ITERATIONS ?= 500
STAGE2B_ITERATIONS ?= 801
STAGE2C_ITERATIONS ?= 600
STAGE2D_ITERATIONS ?= 450
STAGE2E_ITERATIONS ?= 350
STAGE2M_ITERATIONS ?= 250
STAGE2X_ITERATIONS ?= 50
STAGE2Y_ITERATIONS ?= 50
STAGE2ZT_ITERATIONS ?= 50
# Extra `drl-maca train` arguments of every run. By default `--set bf16=false` on a CPU without
# bfloat16 hardware (neither amx_bf16 nor avx512_bf16 in /proc/cpuinfo), where the bf16 update
# of the configs that ask for it is emulated, 11-13x slower than fp32 (README, "Benchmarks");
# empty where the CPU has it. Evaluated when the recipe runs, after the venv is built.
TRAIN_ARGS ?= $(shell "$(VPY)" -c 'from drl_maca.bench import cpu_has_native_bf16 as f; print("--set bf16=false" if f() is False else "")')
# Stage 1, shared by both recipes, and its deployable copy (policy + normaliser + curve, no critic).
reproduce-stage1: $(STAMP)
	"$(VENV)/bin/drl-maca" train --stage 1 --out runs/stage1 --config fast --seed 0 \
	  --iterations $(STAGE1_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" ship-model runs/stage1 runs/shipped/stage1    # = models/stage1
	cp config/ppo_fast.yaml runs/shipped/stage1/config.yaml
reproduce: reproduce-stage1
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/stage1/model --out runs/stage2 \
	  --config fast_stage2 --seed 0 --iterations $(STAGE2_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/stage2/model --out runs/stage2b \
	  --config fast_stage2b --seed 1 --iterations $(STAGE2B_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/stage2b/model --out runs/stage2c \
	  --config fast_stage2c --seed 2 --iterations $(STAGE2C_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2c runs/shipped/stage2c
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/shipped/stage2c --out runs/stage2d \
	  --config fast_stage2d --seed 4 --iterations $(STAGE2D_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/stage2d/model --out runs/stage2e \
	  --config fast_stage2e --seed 5 --iterations $(STAGE2E_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2e runs/shipped/stage2e    # = the third release's models/stage2
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/shipped/stage2e --out runs/stage2m \
	  --config fast_stage2m --seed 13 --iterations $(STAGE2M_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2m runs/shipped/stage2m --keep-value --laser-offset 0.04    # = the fifth release
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/shipped/stage2m --out runs/stage2x \
	  --config fast_stage2x --seed 24 --iterations $(STAGE2X_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2x runs/shipped/stage2x --keep-value    # = the sixth release
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/shipped/stage2x --out runs/stage2y \
	  --config fast_stage2y --seed 37 --iterations $(STAGE2Y_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2y runs/shipped/stage2y --keep-value    # = the seventh release
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/shipped/stage2y --out runs/stage2zt \
	  --config fast_stage2zt --seed 48 --iterations $(STAGE2ZT_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2zt runs/shipped/stage2_ninth --keep-value
	cp config/ppo_fast_stage2zt.yaml runs/shipped/stage2_ninth/config.yaml
	@echo "trained; to ship: cp -r runs/shipped/stage1 runs/shipped/stage2_ninth models/"

# The 2-hour recipe of models/stage2_direct (not the default model; README, "The shipped
# models"): stage 1 (reproduce-stage1, shared with `make reproduce`), one stage-2 run straight
# from the shipped stage-1 model (no critic: the config warms one up) with the settings the
# chain ended with (config/ppo_fast_stage2_direct.yaml), then two steps with 2zt's settings
# (half the noise, the imitation term towards the shield; config/ppo_fast_stage2_direct_step.yaml),
# each from the one before. The shipped copy was trained as the runs H3 (stopped at iteration
# 1,481; the next step started from its iteration 1,200, and no setting depends on a run's
# length), H4 and H11 (docs/experiments.md, "Session 25"-"Session 27"): 6,535 s on this 2-core
# machine. Other seeds reached only validation A 0.88 (session 26, seed 73) and 0.87 (session
# 28, seeds 85/86/87) after one step: the result depends on the seeds.
STAGE2_DIRECT_ITERATIONS ?= 1200
STAGE2_DIRECT_STEP_ITERATIONS ?= 50
reproduce-direct: reproduce-stage1
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/shipped/stage1 --out runs/stage2_direct \
	  --config fast_stage2_direct --seed 69 --iterations $(STAGE2_DIRECT_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/stage2_direct/model --out runs/stage2_direct_s1 \
	  --config fast_stage2_direct_step --seed 70 --iterations $(STAGE2_DIRECT_STEP_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/stage2_direct_s1/model --out runs/stage2_direct_s2 \
	  --config fast_stage2_direct_step --seed 77 --iterations $(STAGE2_DIRECT_STEP_ITERATIONS) --resume $(TRAIN_ARGS)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_direct_s2 runs/shipped/stage2_direct --keep-value
	cp config/ppo_fast_stage2_direct_step.yaml runs/shipped/stage2_direct/config.yaml
	@echo "trained; to ship: cp -r runs/shipped/stage2_direct models/"

# The tenth release (models/stage2_tenth, the default models/stage2 in sessions 31-34;
# `reproduce-corridor` below starts from it): the ninth release
# (`reproduce`'s runs/shipped/stage2_ninth = models/stage2_ninth) continued with its critic for
# 50 iterations on 2zt's mix plus two converging flows, an open group swap and a 15-robot
# random group, the 2-hour model (`reproduce-direct`'s runs/shipped/stage2_direct =
# models/stage2_direct) labelling the converging flows and the ninth itself every other group
# (config/ppo_fast_stage2_crowd.yaml, whose teacher paths name the shipped copies; here they
# are the runs' own). The shipped copy is run T22 of session 30 (581 s on this 2-core machine,
# the machine shared), the better of two seeds on the three validation sets; from copies of the
# shipped teachers this recipe repeated it bit for bit in 176 s (docs/experiments.md, "Session
# 30" and "Session 31").
STAGE2_CROWD_ITERATIONS ?= 50
reproduce-crowd: reproduce reproduce-direct
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/shipped/stage2_ninth --out runs/stage2_crowd \
	  --config fast_stage2_crowd --seed 91 --iterations $(STAGE2_CROWD_ITERATIONS) --resume $(TRAIN_ARGS) \
	  --set teacher_model=runs/shipped/stage2_direct --set teacher_others=runs/shipped/stage2_ninth
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_crowd runs/shipped/stage2_tenth --keep-value
	cp config/ppo_fast_stage2_crowd.yaml runs/shipped/stage2_tenth/config.yaml
	@echo "trained; to ship: cp -r runs/shipped/stage1 runs/shipped/stage2_tenth runs/shipped/stage2_ninth runs/shipped/stage2_direct models/"

# The eleventh release (models/stage2_eleventh, the default of sessions 35-37): the tenth release
# taught the corridor passes of the privileged look-ahead planner around it (`--policy
# planner:DIR`) by recorded demonstrations (`drl-maca demos`, PPOConfig.demo_imitation), in three
# rounds; each round records the planner around the latest model on the three corridor-family
# training groups and continues that model with config/ppo_fast_stage2_corridor.yaml, held to
# itself by the teacher term except on those groups (docs/experiments.md, "Session 34" and
# "Session 35"). CORRIDOR_FROM is the tenth: by default the copy `reproduce-crowd` trains
# (which runs every recipe above first, hours); CORRIDOR_FROM=models/stage2_tenth runs this
# recipe alone from the shipped tenth (the shipped models/stage2 was trained so: 1,935 s in
# fp32 on the 2-core AMD EPYC of session 35). Resumable: a demonstration file that exists is
# kept, every run continues from its checkpoint.
CORRIDOR_FROM ?= runs/shipped/stage2_tenth
STAGE2_CORRIDOR1_ITERATIONS ?= 100
STAGE2_CORRIDOR_ITERATIONS ?= 75
CORRIDOR_DEMOS := runs/corridor_demos
CORRIDOR_GROUPS := --scenario train_squeeze_corridor:6 --scenario train_blocked_corridor:6 --scenario train_lane_block:4
# the planned steps of rounds 1..k, listed twice, then round 1's own steps (a1)
CORRIDOR_R1 := $(CORRIDOR_DEMOS)/r1.npz
CORRIDOR_R12 := $(CORRIDOR_R1),$(CORRIDOR_DEMOS)/r2.npz
CORRIDOR_R123 := $(CORRIDOR_R12),$(CORRIDOR_DEMOS)/r3.npz
CORRIDOR_A1 := $(CORRIDOR_DEMOS)/a1.npz
reproduce-corridor: $(if $(filter runs/shipped/stage2_tenth,$(CORRIDOR_FROM)),reproduce-crowd,$(STAMP))
	test -f $(CORRIDOR_DEMOS)/r1.npz || "$(VENV)/bin/drl-maca" demos --policy planner:$(CORRIDOR_FROM) \
	  $(CORRIDOR_GROUPS) --repeats 30 --seed 21000 --out $(CORRIDOR_DEMOS)/r1.npz
	test -f $(CORRIDOR_DEMOS)/a1.npz || "$(VENV)/bin/drl-maca" demos --policy planner:$(CORRIDOR_FROM) \
	  $(CORRIDOR_GROUPS) --repeats 30 --seed 21000 --all-steps --out $(CORRIDOR_DEMOS)/a1.npz
	"$(VENV)/bin/drl-maca" train --stage 2 --init $(CORRIDOR_FROM) --out runs/stage2_corridor1 \
	  --config fast_stage2_corridor --seed 112 --iterations $(STAGE2_CORRIDOR1_ITERATIONS) --snapshot-every 25 --resume $(TRAIN_ARGS) \
	  --set teacher_model=$(CORRIDOR_FROM) --set teacher_others=$(CORRIDOR_FROM) --set demo_path=$(CORRIDOR_R1),$(CORRIDOR_A1)
	test -f $(CORRIDOR_DEMOS)/r2.npz || "$(VENV)/bin/drl-maca" demos --policy planner:runs/stage2_corridor1/snapshots/it000075 \
	  $(CORRIDOR_GROUPS) --repeats 30 --seed 22000 --out $(CORRIDOR_DEMOS)/r2.npz
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/stage2_corridor1/model --out runs/stage2_corridor2 \
	  --config fast_stage2_corridor --seed 113 --iterations $(STAGE2_CORRIDOR_ITERATIONS) --resume $(TRAIN_ARGS) \
	  --set teacher_model=runs/stage2_corridor1/model --set teacher_others=runs/stage2_corridor1/model \
	  --set demo_path=$(CORRIDOR_R12),$(CORRIDOR_R12),$(CORRIDOR_A1)
	test -f $(CORRIDOR_DEMOS)/r3.npz || "$(VENV)/bin/drl-maca" demos --policy planner:runs/stage2_corridor2/model \
	  $(CORRIDOR_GROUPS) --repeats 30 --seed 23000 --out $(CORRIDOR_DEMOS)/r3.npz
	"$(VENV)/bin/drl-maca" train --stage 2 --init runs/stage2_corridor2/model --out runs/stage2_corridor3 \
	  --config fast_stage2_corridor --seed 114 --iterations $(STAGE2_CORRIDOR_ITERATIONS) --resume $(TRAIN_ARGS) \
	  --set teacher_model=runs/stage2_corridor2/model --set teacher_others=runs/stage2_corridor2/model \
	  --set demo_path=$(CORRIDOR_R123),$(CORRIDOR_R123),$(CORRIDOR_A1)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_corridor3 runs/shipped/stage2_eleventh --keep-value
	cp config/ppo_fast_stage2_corridor.yaml runs/shipped/stage2_eleventh/config.yaml
	@echo "trained; to ship: cp -r runs/shipped/stage2_eleventh models/"

# The seventeenth release (models/stage2_seventeenth, the default from session 41 to 45; the pace
# rounds below start from it): the eleventh release
# with the safety shield's corrections of its own actions folded into its network, in six rounds
# (`drl-maca distill`, drl_maca/rl/distill.py). Round 1 (the twelfth release, session 38):
# inverse-range input channels added with zero weights, then regression on every step of the
# eleventh's own deterministic episodes on four crowded and the three corridor-family training
# groups, the shield's correction where it would act, the model's own action elsewhere. Round 2
# (the thirteenth, session 39): the same on the twelfth's own episodes (new seeds), the states
# the first round's changes lead to. Rounds 3 and 4 (the fourteenth and fifteenth, session 40):
# the same with go labels where the model stalls beside a surface with the way ahead clear.
# Rounds 5 and 6 (the sixteenth and seventeenth, session 41): the same with cruise labels too
# (top speed where nothing is within 2 m and the goal is ahead)
# (docs/experiments.md, "Session 38" to "Session 41"). DISTILL_FROM is the eleventh: by default
# the copy `reproduce-corridor` trains (which runs every recipe above first, hours);
# DISTILL_FROM=models/stage2_eleventh runs this recipe alone from the shipped eleventh (the
# shipped seventeenth was made so on the 2-core AMD EPYC of sessions 38-41, fp32: round 1 alone
# 8.5 min, rounds 3-6 ~9-10 min each; since session 44 a fit measures the student ~3x faster,
# the same weights). Resumable: a state file or a distilled model that exists is kept.
DISTILL_FROM ?= runs/shipped/stage2_eleventh
DISTILL_STATES := runs/distill_states
DISTILL_CROWD := --scenario train_random_dense:15 --scenario train_group_swap:12 --scenario train_random:15 --scenario train_converge:12
# One round: $(call distill_round,MODEL,STATES SUFFIX,CROWD SEED,CORRIDOR SEED,OUT[,DISTILL OPTIONS[,REPEATS]]):
# MODEL's own states on the crowded and the corridor-family groups (REPEATS episodes each,
# default 25), then MODEL distilled on them into OUT.
define distill_round
test -f $(DISTILL_STATES)/crowd$(2).npz || "$(VENV)/bin/drl-maca" demos --policy $(1) --all-steps \
  $(DISTILL_CROWD) --repeats $(if $(7),$(7),25) --seed $(3) --out $(DISTILL_STATES)/crowd$(2).npz
test -f $(DISTILL_STATES)/corridor$(2).npz || "$(VENV)/bin/drl-maca" demos --policy $(1) --all-steps \
  $(CORRIDOR_GROUPS) --repeats $(if $(7),$(7),25) --seed $(4) --out $(DISTILL_STATES)/corridor$(2).npz
test -f $(5)/model.json || "$(VENV)/bin/drl-maca" distill --model $(1) \
  --states $(DISTILL_STATES)/crowd$(2).npz,$(DISTILL_STATES)/corridor$(2).npz --out $(5)$(if $(6), $(6))
endef
# Rounds 3 and 4's go labels (session 40): where the model stalls beside a surface with the way ahead
# clear, drive on at 0.5 m/s as far as the shield lets it (drl_maca.rl.distill.go_labels).
DISTILL_GO := --go-speed 0.5 --go-side 0.5
# Rounds 5 and 6's cruise labels (session 41): where nothing is within 2 m in any stacked frame and
# the goal within 0.5 rad ahead, drive at top speed (drl_maca.rl.distill.cruise_labels).
DISTILL_CRUISE := $(DISTILL_GO) --cruise-clear 2.0
reproduce-distill: $(if $(filter runs/shipped/stage2_eleventh,$(DISTILL_FROM)),reproduce-corridor,$(STAMP))
	$(call distill_round,$(DISTILL_FROM),,35000,36000,runs/stage2_distill)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_distill runs/shipped/stage2_twelfth --keep-value
	$(call distill_round,runs/shipped/stage2_twelfth,2,37000,37500,runs/stage2_distill2)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_distill2 runs/shipped/stage2_thirteenth --keep-value
	$(call distill_round,runs/shipped/stage2_thirteenth,3,38000,38500,runs/stage2_distill3,$(DISTILL_GO))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_distill3 runs/shipped/stage2_fourteenth --keep-value
	$(call distill_round,runs/shipped/stage2_fourteenth,4,39000,39500,runs/stage2_distill4,$(DISTILL_GO))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_distill4 runs/shipped/stage2_fifteenth --keep-value
	$(call distill_round,runs/shipped/stage2_fifteenth,5,40000,40500,runs/stage2_distill5,$(DISTILL_CRUISE))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_distill5 runs/shipped/stage2_sixteenth --keep-value
	$(call distill_round,runs/shipped/stage2_sixteenth,6,41000,41500,runs/stage2_distill6,$(DISTILL_CRUISE))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_distill6 runs/shipped/stage2_seventeenth --keep-value
	@echo "distilled; to ship: cp -r runs/shipped/stage2_seventeenth models/"

# The 2-hour model distilled (models/stage2_direct_distilled, session 44; not the default): the
# 2-hour model (models/stage2_direct, `reproduce-direct` above) with the safety shield's
# corrections of its own actions, the go and the cruise labels folded into its network in three
# rounds of the recipe above (the same groups, new seeds, rounds 5-6's options from round 1), each
# fit under bfloat16 autocast and measured only before and after (DIRECT_DISTILL_FAST: ~2x faster
# on a CPU with AVX-512 BF16 or AMX, slower without; session 43's four fp32 rounds took 2 h 14 min
# from scratch, these 3 fit in 2 h). DIRECT_DISTILL_FROM is the 2-hour model: by default the copy
# `reproduce-direct` trains (1 h 49 min); DIRECT_DISTILL_FROM=models/stage2_direct runs this recipe
# alone from the shipped copy (on the 2-core AMD EPYC of sessions 43-44 with AVX-512 BF16: ~11
# min). Resumable as the recipe above.
DIRECT_DISTILL_FROM ?= runs/shipped/stage2_direct
DIRECT_DISTILL_FAST := $(DISTILL_CRUISE) --bf16 --measure-every 0
reproduce-direct-distill: $(if $(filter runs/shipped/stage2_direct,$(DIRECT_DISTILL_FROM)),reproduce-direct,$(STAMP))
	$(call distill_round,$(DIRECT_DISTILL_FROM),_direct1,43000,43500,runs/stage2_direct_distill_bf1,$(DIRECT_DISTILL_FAST))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_direct_distill_bf1 runs/shipped/stage2_direct_distilled_bf1 --keep-value
	$(call distill_round,runs/shipped/stage2_direct_distilled_bf1,_direct_bf2,44000,44500,runs/stage2_direct_distill_bf2,$(DIRECT_DISTILL_FAST))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_direct_distill_bf2 runs/shipped/stage2_direct_distilled_bf2 --keep-value
	$(call distill_round,runs/shipped/stage2_direct_distilled_bf2,_direct_bf3,45000,45500,runs/stage2_direct_distill_bf3,$(DIRECT_DISTILL_FAST))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_direct_distill_bf3 runs/shipped/stage2_direct_distilled --keep-value
	@echo "distilled; to ship: cp -r runs/shipped/stage2_direct_distilled models/"

# Pace labels (the eighteenth release, models/stage2_eighteenth, session 45: rounds 1-2; the
# nineteenth, models/stage2_nineteenth, session 46: rounds 3-4; the default models/stage2 since
# session 47, the twentieth release: rounds 5-8): the seventeenth (reproduce-distill's last round,
# models/stage2_seventeenth) distilled in two pace rounds, a third pace round and a settling round,
# a fourth pace round and three settling rounds. The pace rounds (1, 2, 3 and 5) each record the
# model's own states with NH-ORCA's action on the ground truth beside each (`drl-maca demos
# --teacher nh-orca`: privileged labels, never an input) on the crowded groups, two circles and
# the corridor family, one file per group (group i of a round seeded SEED + 100 i), and distil the
# model on them with round 6's labels
# plus pace labels (NH-ORCA's v where a return is within 3 m, no static obstacle within 2 m and
# the goal farther than 1 m, where it is faster; the model's own turn) and the arrival anchored
# (the model's means weighted where the goal is within 1 m); from round 2 also with arrive labels
# (stand and turn to a goal within 0.3 m and more than 1 rad off the heading). The settling rounds
# (4, 6, 7 and 8: PACE_SETTLE, below) settle the round before without pace labels. Fit under bf16
# (docs/experiments.md, "Session 45" to "Session 47"). PACE_FROM is the seventeenth: by default
# the copy `reproduce-distill` ships (which runs every recipe above first, hours);
# PACE_FROM=models/stage2_seventeenth runs this recipe alone from the shipped copy (the shipped
# models were made so on 2-core AMD EPYCs with AVX-512 BF16: rounds 1-2 in session 45, ~6 min a
# round; rounds 3-4 in session 46, 7 min 45 s together; rounds 5-8 in session 47). Resumable as
# the recipes above.
PACE_FROM ?= runs/shipped/stage2_seventeenth
PACE_STATES := runs/pace_states
PACE_CROWD := train_random_dense:15 train_group_swap:12 train_random:15 train_converge:12 train_circle:12 train_circle_even:20
PACE_CORRIDOR := train_squeeze_corridor:6 train_blocked_corridor:6 train_lane_block:4
PACE_OPTS := $(DISTILL_CRUISE) --pace-near 3.0 --anchor-goal 1.0 --bf16 --measure-every 0
# A settling round (session 46: round 4 settles round 3; session 47: rounds 6-8 settle round 5):
# the distillation's own round (distill_round: the crowded and the corridor-family groups, no
# teacher) with every label of the pace round before but the pace labels.
PACE_SETTLE := $(DISTILL_CRUISE) --bf16 --measure-every 0 --anchor-goal 1.0 --arrive-goal 0.3
# $(call pace_file,ROUND,GROUP): a round's state file of one group; pace_files: of GROUPS, comma-separated
pace_file = $(PACE_STATES)/$(1)_$(subst :,_,$(2)).npz
pace_files = $(subst $(eval) ,$(comma),$(foreach g,$(2),$(call pace_file,$(1),$(g))))
comma := ,
# $(call pace_demos,MODEL,ROUND,GROUP,SEED): MODEL's states on GROUP with NH-ORCA's labels
pace_demos = test -f $(call pace_file,$(2),$(3)) || "$(VENV)/bin/drl-maca" demos --policy $(1) --all-steps --teacher nh-orca --scenario $(3) --repeats 25 --seed $(4) --out $(call pace_file,$(2),$(3))
# $(call pace_record,MODEL,ROUND,GROUPS,SEED): pace_demos of each of GROUPS, group i seeded SEED + 100 i
define pace_record
$(foreach i,$(shell seq 0 $$(($(words $(3)) - 1))),$(call pace_demos,$(1),$(2),$(word $(shell echo $$(($(i) + 1))),$(3)),$(shell echo $$(($(4) + 100 * $(i)))))
)
endef
# $(call pace_round,MODEL,ROUND,CROWD SEED,CORRIDOR SEED,OUT[,MORE OPTIONS])
define pace_round
$(call pace_record,$(1),$(2),$(PACE_CROWD),$(3))
$(call pace_record,$(1),$(2),$(PACE_CORRIDOR),$(4))
test -f $(5)/model.json || "$(VENV)/bin/drl-maca" distill --model $(1) \
  --states $(call pace_files,$(2),$(PACE_CROWD)),$(call pace_files,$(2),$(PACE_CORRIDOR)) --out $(5) $(PACE_OPTS)$(if $(6), $(6))
endef
reproduce-pace: $(if $(filter runs/shipped/stage2_seventeenth,$(PACE_FROM)),reproduce-distill,$(STAMP))
	$(call pace_round,$(PACE_FROM),r1,46000,46500,runs/stage2_pace1)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_pace1 runs/shipped/stage2_pace1 --keep-value
	$(call pace_round,runs/shipped/stage2_pace1,r2,47000,47500,runs/stage2_pace2,--arrive-goal 0.3)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_pace2 runs/shipped/stage2_eighteenth --keep-value
	$(call pace_round,runs/shipped/stage2_eighteenth,r3,48000,48500,runs/stage2_pace3,--arrive-goal 0.3)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_pace3 runs/shipped/stage2_pace3 --keep-value
	$(call distill_round,runs/shipped/stage2_pace3,_p4,51000,51500,runs/stage2_pace4,$(PACE_SETTLE))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_pace4 runs/shipped/stage2_nineteenth --keep-value
	$(call pace_round,runs/shipped/stage2_nineteenth,r5,61000,61500,runs/stage2_pace5,--arrive-goal 0.3)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_pace5 runs/shipped/stage2_pace5 --keep-value
	$(call distill_round,runs/shipped/stage2_pace5,_p6,62000,62500,runs/stage2_pace6,$(PACE_SETTLE))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_pace6 runs/shipped/stage2_pace6 --keep-value
	$(call distill_round,runs/shipped/stage2_pace6,_p7,63000,63500,runs/stage2_pace7,$(PACE_SETTLE))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_pace7 runs/shipped/stage2_pace7 --keep-value
	$(call distill_round,runs/shipped/stage2_pace7,_p8,64000,64500,runs/stage2_pace8,$(PACE_SETTLE))
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_pace8 runs/shipped/stage2 --keep-value
	@echo "distilled; to ship: cp -r runs/shipped/stage2 models/"

# The 2-hour model paced (models/stage2_direct_paced, session 48; not the default): the 2-hour
# model distilled (reproduce-direct-distill's last round, models/stage2_direct_distilled) in
# reproduce-pace's first pace round (its groups and options; states `d1`, seeds 48000 + 100 i /
# 48500 + 100 i, the seeds of reproduce-pace's round 3 on another model: session 46 ran this
# round) and three short settling rounds
# (distill_round with PACE_SETTLE on 12 episodes of each group instead of 25: half the states,
# half the fit, so that the lineage stays within the 2 hours). DIRECT_PACE_FROM is the 2-hour
# model distilled: by default the copy `reproduce-direct-distill` ships (which runs
# reproduce-direct first); DIRECT_PACE_FROM=models/stage2_direct_distilled runs this recipe alone
# from the shipped copy (docs/experiments.md, "Session 48"). Resumable as the recipes above.
DIRECT_PACE_FROM ?= runs/shipped/stage2_direct_distilled
reproduce-direct-pace: $(if $(filter runs/shipped/stage2_direct_distilled,$(DIRECT_PACE_FROM)),reproduce-direct-distill,$(STAMP))
	$(call pace_round,$(DIRECT_PACE_FROM),d1,48000,48500,runs/stage2_direct_pace1)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_direct_pace1 runs/shipped/stage2_direct_pace1 --keep-value
	$(call distill_round,runs/shipped/stage2_direct_pace1,_dh1,72000,72500,runs/stage2_direct_settle1,$(PACE_SETTLE),12)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_direct_settle1 runs/shipped/stage2_direct_settle1 --keep-value
	$(call distill_round,runs/shipped/stage2_direct_settle1,_dh2,73000,73500,runs/stage2_direct_settle2,$(PACE_SETTLE),12)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_direct_settle2 runs/shipped/stage2_direct_settle2 --keep-value
	$(call distill_round,runs/shipped/stage2_direct_settle2,_dh3,74000,74500,runs/stage2_direct_settle3,$(PACE_SETTLE),12)
	"$(VENV)/bin/drl-maca" ship-model runs/stage2_direct_settle3 runs/shipped/stage2_direct_paced --keep-value
	@echo "distilled; to ship: cp -r runs/shipped/stage2_direct_paced models/"

clean:
	rm -rf build install log out .pytest_cache *.egg-info
	find . -path ./.venv -prune -o -name __pycache__ -type d -prune -exec rm -rf {} +

distclean: clean
	rm -rf "$(VENV)"
