# Quick start (fresh machine, Python 3.11): `make demo` runs the paper's scenario end to end,
# `make test` runs the whole suite. Both create .venv and install the package into it first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
OUT ?= results
SOURCES := $(shell find dcnlp_planner msg_adapters -name '*.py' 2>/dev/null) \
	setup.py setup.cfg package.xml $(wildcard config/*.yaml) $(wildcard launch/*.py) \
	$(wildcard bags/*/*) $(wildcard maps/*) rosdep.yaml
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: demo test bench cell-map venv clean

venv: $(VENV)/.stamp-package

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)

# Dependencies change only with setup.py; reinstalling them is what takes minutes.
$(VENV)/.stamp-deps: setup.py | $(BIN)/python
	$(BIN)/pip install --quiet --disable-pip-version-check '.[ros,test]'
	touch $@

# The package itself is reinstalled whenever a source file changes, so the console
# scripts in .venv/bin always run the code in this tree.
$(VENV)/.stamp-package: $(VENV)/.stamp-deps $(SOURCES)
	$(BIN)/pip install --quiet --disable-pip-version-check --no-deps --force-reinstall .
	touch $@

demo: venv
	$(BIN)/dcnlp -v solve --out $(OUT)/case0 --plot $(OUT)/case0
	$(BIN)/dcnlp solve --catch intercept --out $(OUT)/case0_intercept --plot $(OUT)/case0_intercept
	@echo "Case 0 both ways (soft: moves with the ball, then carries it to rest; intercept: the paper's):"
	$(BIN)/python -m dcnlp_planner.tools.modes $(OUT)/case0 $(OUT)/case0_intercept
	$(BIN)/dcnlp sweep --out $(OUT)/sweep --plot $(OUT)/sweep
	$(BIN)/dcnlp sweep --paper --accept-inaccurate --out $(OUT)/sweep_paper --plot $(OUT)/sweep_paper
	$(BIN)/dcnlp record-samples --out $(OUT)/bags
	$(BIN)/replay info $(OUT)/bags/sweep
	$(BIN)/replay $(OUT)/bags/sweep
	$(BIN)/dcnlp catch-bench --quick --throws 3 --plot $(OUT)/catch
	$(BIN)/dcnlp map --quick --out $(OUT)/map/quick_map.npz --plot $(OUT)/map
	@echo "results, figures and recordings in $(OUT)/"

# One worker per core, at most 4 (each module on one worker, so its fixtures are built once;
# every worker has ROS domains of its own, test/ros_harness.py). PYTEST_WORKERS=0: one process.
PYTEST_WORKERS ?= auto
test: venv
	$(BIN)/python -m pytest -q -n $(PYTEST_WORKERS) --maxprocesses 4 --dist loadfile

bench: venv
	$(BIN)/dcnlp bench

# The solution library shipped as the node's default (maps/README.md): run it again when
# test_shipped_map says the NLP's layout has changed.
cell-map: venv
	$(BIN)/dcnlp map --quick --segments 30 --max-obstacles 4 --y -1.0 1.0 6 \
		--velocity 0 0 0 --velocity 0 0 2 --velocity 0 0 3 --out maps/cell_map.npz

clean:
	rm -rf $(VENV) build *.egg-info $(OUT)
