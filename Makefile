# Two commands do all the set-up on a fresh machine with Python 3 and make:
#   make demo   runs the main job on the embedded default data and weights
#   make test   passes the tests
PYTHON ?= python3
VENV ?= .venv
TORCH_SPEC ?= torch==2.13.0
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# DDS stays on loopback; each run gets its own domain id (0..101 are valid for Fast DDS defaults).
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
ROS_DOMAIN_ID ?= $(shell $(PYTHON) -c "import os,random; print(random.Random(os.getpid()).randint(1, 100))")
export ROS_DOMAIN_ID

.PHONY: install test lint demo clean

$(STAMP): setup.py setup.cfg package.xml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[ros,onnx,test]"
	touch $(STAMP)

install: $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q test

# The main job on the embedded synthetic world: kitti_synth -> kitti_to_bag -> bag_player + vo_node -> kitti_eval.
demo: $(STAMP)
	$(BIN)/yolopoint_demo --out demo_out

clean:
	rm -rf $(VENV) build install log *.egg-info
