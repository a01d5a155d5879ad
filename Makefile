# LAA Studio: set-up, demo, tests. Works on a fresh Debian/Ubuntu machine with Python 3.11.
VENV   ?= .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.setup-done

.PHONY: setup demo test bench package clean

setup: $(STAMP)

$(STAMP): requirements.txt pyproject.toml .ci/system-deps.sh
	bash .ci/system-deps.sh
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -r requirements.txt
	$(PY) -m pip install -q --no-deps -e .
	touch $(STAMP)

demo: setup
	$(VENV)/bin/laa-studio --demo

test: setup
	$(PY) -m pytest -q -p no:cacheprovider

bench: setup  # make bench BENCH="analysis segment" (default: every benchmark; some take long)
	$(PY) benchmarks/run_all.py $(BENCH)

package: setup
	bash packaging/build.sh

clean:
	rm -rf $(VENV) build dist test-artifacts
