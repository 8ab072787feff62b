# `make run` and `make test` build .venv on first use, and rebuild it when pyproject.toml changes.
PYTHON ?= python3
VENV := .venv
STAMP := $(VENV)/.installed

.PHONY: run test bench jitter install clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(VENV)/bin/python -m pip install --quiet --upgrade pip
	$(VENV)/bin/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

run: $(STAMP)
	$(VENV)/bin/ufmd run --sim --autostart --config systemd/ufmd-sim.toml --state-dir .ufmd/state

test: $(STAMP)
	$(VENV)/bin/python -m pytest -q

bench: $(STAMP)
	$(VENV)/bin/python bench/loop.py

jitter: $(STAMP)
	$(VENV)/bin/python bench/jitter.py

# On the rig PC, as root: the venv in /opt/ufmd, /etc/ufmd, the unit (README, "Run it on the rig").
# `make install DESTDIR=/tmp/x` installs the files under /tmp/x and only prints the system steps.
install:
	DESTDIR="$(DESTDIR)" systemd/install.sh

clean:
	rm -rf $(VENV) build *.egg-info
