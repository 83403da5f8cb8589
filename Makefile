# Convenience targets; the README's two commands need none of them.
PY := .venv/bin/python

.PHONY: test bench bench-quick demo

test:
	bash scripts/test.sh

demo:
	bash scripts/demo.sh

bench:          ## every benchmark at its full size; writes docs/benchmarks/summary.md and .json (committed)
	bash scripts/setup.sh
	$(PY) benchmarks/run_all.py

bench-quick:    ## tiny sizes, to check that the scripts run (figures mean nothing)
	$(PY) benchmarks/run_all.py --quick --out benchmarks/results/quick
