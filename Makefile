# `make demo` and `make test` each set up what is missing first (tools/setup.sh).
.PHONY: setup demo test assets clean-cache

setup:
	@bash tools/setup.sh

demo: setup
	.venv/bin/workbench demo

test: setup
	PYVISTA_OFF_SCREEN=true .venv/bin/python -m pytest -q $(PYTEST_ARGS)

assets: setup
	.venv/bin/workbench assets fetch

clean-cache:
	rm -rf data/assets .workbench-cache
