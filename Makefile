# The README's two commands: `make demo` (the main job) and `make test`.
# Both create .venv/ at the repo root when missing and install the project into it (editable).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test build clean

$(STAMP): pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	@touch $@

build: $(STAMP)
	$(BIN)/fivebar build

demo: $(STAMP)
	$(BIN)/fivebar demo

# pytest exits 5 when it collected no test: that is a failure here, not a pass.
test: build
	@$(BIN)/python -m pytest tests; rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests"; exit 1; fi; exit $$rc

clean:
	rm -rf build results
