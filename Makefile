# The two commands of a fresh clone: `make demo` and `make test`.
# Both create or reuse .venv and install what they need (idempotent).

VENV   ?= .venv
PYTHON ?= python3
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

# DDS discovery stays on loopback for every ROS process started from here.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export PYTHONPATH := $(CURDIR)$(if $(PYTHONPATH),:$(PYTHONPATH))
export MPLBACKEND := Agg

.PHONY: demo test doc benchmark bench-core bench-urdf bench-process-bag bench-node bench-accuracy \
	bench-effort bench-fleet bench-identification bench-startup bench-overload bench-excitation \
	bench-recording \
	clean

$(STAMP): requirements.txt requirements-test.txt
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements-test.txt
	touch $(STAMP)

# Writes ./output/demo_<date>_<time>/; e.g. make demo DEMO_ARGS="--output-dir DIR".
demo: $(STAMP)
	$(PY) -m prr_dynamics_ros.tools.demo $(DEMO_ARGS)

test: $(STAMP)
	$(PY) -m pytest -q

# Regenerates the generated parts of doc/: the node's parameter table in doc/node.md.
doc: $(STAMP)
	$(PY) -m prr_dynamics_ros.ros.parameter_table --write doc/node.md

# Benchmarks are run by hand; each prints its figures and the ratio to a
# baseline measured in the same run. `make benchmark` runs all of them.
benchmark: bench-core bench-urdf bench-process-bag bench-node bench-accuracy bench-effort \
	bench-fleet bench-identification bench-startup bench-overload bench-excitation bench-recording

bench-core: $(STAMP)
	$(PY) benchmarks/bench_core.py

bench-urdf: $(STAMP)
	$(PY) benchmarks/bench_urdf.py

bench-process-bag: $(STAMP)
	$(PY) benchmarks/bench_process_bag.py

bench-node: $(STAMP)
	$(PY) benchmarks/bench_node.py

bench-accuracy: $(STAMP)
	$(PY) benchmarks/bench_accuracy.py --figure doc/estimation.png

bench-effort: $(STAMP)
	$(PY) benchmarks/bench_effort.py

bench-fleet: $(STAMP)
	$(PY) benchmarks/bench_fleet.py

bench-identification: $(STAMP)
	$(PY) benchmarks/bench_identification.py
	$(PY) benchmarks/bench_payload_identification.py

bench-startup: $(STAMP)
	$(PY) benchmarks/bench_startup.py

bench-overload: $(STAMP)
	$(PY) benchmarks/bench_overload.py

bench-excitation: $(STAMP)
	$(PY) benchmarks/bench_excitation.py

bench-recording: $(STAMP)
	$(PY) benchmarks/bench_recording.py

clean:
	rm -rf $(VENV) build install log output .pytest_cache
