# bicycle-hil — every target installs what it needs on a fresh Debian machine.
SHELL := /bin/bash
VENV  := .venv
PY    := $(VENV)/bin/python
SUDO  := $(shell [ "$$(id -u)" -eq 0 ] || echo sudo)

# Debian packages the project needs (installed only when missing).
APT_PKGS := gcc-avr avr-libc binutils-avr simavr libsimavr-dev libelf-dev \
            mosquitto avrdude arduino-core-avr libcmocka-dev pkg-config \
            chromium chromium-driver

.PHONY: all deps venv firmware test test-c test-py lint demo bench clean

all: firmware venv

deps: $(VENV)/.apt-ok

$(VENV)/.apt-ok: Makefile
	@missing=""; for p in $(APT_PKGS); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "== apt-get install:$$missing"; \
	  $(SUDO) apt-get update -qq && \
	  DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq --no-install-recommends $$missing; \
	fi
	@mkdir -p $(VENV) && touch $@

venv: $(VENV)/.installed

$(VENV)/.installed: pyproject.toml
	python3 -m venv $(VENV)
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[dev]'
	@touch $@

firmware: deps
	$(MAKE) -C firmware all

test-c: deps
	$(MAKE) -C firmware all test

lint: venv
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

test-py: deps venv firmware
	$(VENV)/bin/pytest

# The whole suite: firmware build + C unit tests, lint, Python tests.
test: deps venv
	$(MAKE) test-c
	$(MAKE) lint
	$(MAKE) test-py

demo: deps venv firmware
	$(VENV)/bin/hil demo

bench: deps venv firmware
	@for b in bench/*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	$(MAKE) -C firmware clean
	rm -rf $(VENV) .pytest_cache .ruff_cache
