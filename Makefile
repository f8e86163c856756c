# Strider: `make demo` sets up and tracks sample_data/walk; `make test` sets up and runs the tests.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed
OS_PACKAGES := libusb-1.0-0 libegl1 libgl1 libegl-mesa0 libgl1-mesa-dri

.PHONY: setup os-packages demo test bench lint clean

setup: os-packages $(STAMP)

os-packages:
	@missing=""; for p in $(OS_PACKAGES); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  if ! command -v dpkg-query >/dev/null; then echo "not a Debian/Ubuntu system: install the equivalents of:$$missing"; \
	  elif [ "$$(id -u)" = "0" ]; then echo "installing OS packages:$$missing"; \
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null; \
	  else echo "Strider needs OS packages. Run:  sudo apt-get install -y$$missing"; exit 1; fi; \
	fi

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	@touch $(STAMP)

demo: setup
	$(VENV)/bin/strider track sample_data/walk -o out/walk --overwrite
	$(VENV)/bin/strider eval out/walk sample_data/walk/truth

test: setup
	$(VENV)/bin/ruff check .
	$(VENV)/bin/python -m pytest

bench: setup
	@for b in benchmarks/*.py; do echo "== $$b"; $(PY) -P $$b || exit 1; done

clean:
	rm -rf $(VENV) out
