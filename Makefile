# The two commands of the README. Both install what they need on a fresh machine (see scripts/).
.PHONY: run test lint fuzz

run:
	bash scripts/run.sh

test:
	bash scripts/test.sh

lint:
	bash scripts/lint.sh

fuzz:
	bash scripts/fuzz.sh
