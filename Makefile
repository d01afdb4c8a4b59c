# Two commands for a new user:  make demo   (set up, write a dataset)   make test   (set up, run the tests)
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
DEMO_OUT ?= demo-out
DEMO_ARGS ?= --num 1 --scale 0.5 --spp 16 --water IB --depth-m 5 --sweep water=I,IB,II,1C

.PHONY: install demo test test-slow test-all bench clean

install: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml constraints.txt
	test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install -q --upgrade pip
	$(PIP) install -q -c constraints.txt torch==2.13.0
	$(PIP) install -q -c constraints.txt -e '.[test,ray,diffusion]'
	touch $@

demo: install
	$(VENV)/bin/aquastereo info
	$(VENV)/bin/aquastereo generate --out $(DEMO_OUT) $(DEMO_ARGS)
	$(VENV)/bin/aquastereo check $(DEMO_OUT)

test: install
	$(PY) -m pytest -q -m "not slow"

test-slow: install
	$(PY) -m pytest -q -m slow

test-all: install
	$(PY) -m pytest -q

bench: install
	$(PY) benchmarks/render_speed.py

clean:
	rm -rf $(DEMO_OUT) .pytest_cache
