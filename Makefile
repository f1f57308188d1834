# The two set-up commands: `make demo` and `make test`. Each creates .venv when missing,
# installs the project into it (pinned by requirements.lock), then does its job.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test install lock clean browser

$(STAMP): pyproject.toml requirements.lock
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	# torch first and pinned: 2.13.0 resolves to the CPU build on the project's machines
	$(BIN)/python -m pip install --quiet torch==2.13.0
	$(BIN)/python -m pip install --quiet -c requirements.lock -e '.[test]'
	@touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/canopy demo

# Debian's Chromium for the browser tests (tests/web drive /usr/bin/chromium through Playwright;
# no browser is downloaded): installed with apt-get when missing and make runs as root, else a
# message says why the browser tests will be skipped. Never a prerequisite of `demo`.
browser:
	@if command -v chromium >/dev/null 2>&1; then :; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then \
	  echo "make: installing Debian's chromium for the browser tests (tests/web)"; \
	  { DEBIAN_FRONTEND=noninteractive apt-get update -qq && \
	    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends chromium; } || \
	  echo "make: apt-get could not install chromium; the browser tests (tests/web) will be skipped" >&2; \
	else echo "make: chromium is missing and cannot be installed here (needs root and apt-get); the browser tests (tests/web) will be skipped" >&2; fi

test: browser
# The suite runs on every core (pytest-xdist; tests/conftest.py keeps each file on one worker and
# the files that use fixed ports or the shared MQTT broker together). PYTEST_XDIST= runs it serially.
PYTEST_XDIST ?= -n auto --dist loadgroup
test: $(STAMP)
	@$(BIN)/python -m pytest $(PYTEST_XDIST) $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests" >&2; exit 1; fi; exit $$rc

lock: $(STAMP)
	$(BIN)/python -m pip freeze --exclude-editable | grep -v '^torch==' > requirements.lock.new
	{ echo '# Exact versions of every installed package (direct and transitive), resolved on Python 3.11 / Linux x86_64.'; \
	  echo '# Regenerate with: make lock   (after changing pyproject.toml)'; echo 'torch==2.13.0'; \
	  cat requirements.lock.new; } > requirements.lock && rm requirements.lock.new

clean:
	rm -rf $(VENV) .canopy .pytest_cache
