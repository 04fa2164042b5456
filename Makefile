# zenflock: two commands do everything on a fresh clone.
#   make run   - the main job (simulated formation flight, report folder with plots)
#   make test  - the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
RUN_STAMP  := $(VENV)/.installed-run
TEST_STAMP := $(VENV)/.installed-test
OUT    ?= out/run
# pip's own configuration on a machine may add find-links or an extra index: the runtime
# install must come from wheels on the index alone (no compiler, no system headers).
PIP_WHEELS_ONLY := --only-binary=:all:

.PHONY: run test bench paper lint clean system-packages

# make run: the runtime dependencies, every one from a wheel (no C compiler needed).
$(RUN_STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet $(PIP_WHEELS_ONLY) -e .
	touch $(RUN_STAMP)

# make test: the test extras too; netfilterqueue (NFQUEUE fault injection) builds from
# its sdist against Debian's libnetfilter-queue-dev, which scripts/system-packages installs.
$(TEST_STAMP): $(RUN_STAMP) pyproject.toml
	scripts/system-packages test --python $(BIN)/python
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(TEST_STAMP)

system-packages:
	scripts/system-packages test --python $(PYTHON)

run: $(RUN_STAMP)
	$(BIN)/zenflock up --out $(OUT)

paper: $(RUN_STAMP)
	$(BIN)/zenflock paper --out out/paper

test: $(TEST_STAMP)
	scripts/system-packages test --python $(BIN)/python
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q --durations=25

lint: $(TEST_STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf out .pytest_cache

bench: $(RUN_STAMP)
	$(BIN)/zenflock bench --out out/bench.json

# docker/: the same processes as containers, one per UAV (docker/README.md).
#   make docker-build                 - base image (debootstrap) + wheels + image, cached
#   make docker-up [SCENARIO=v5|v10]  - router (127.0.0.1:$(DOCKER_ROUTER_PORT)), bridge, UAVs
#   make docker-down                  - remove every container, network and volume of it
DOCKER_COMPOSE  ?= $(shell docker compose version >/dev/null 2>&1 && echo "docker compose" || echo docker-compose)
DOCKER_PROJECT  ?= zenflock
DOCKER_ROUTER_PORT ?= 7447
SCENARIO        ?= default
DOCKER_FILE     := $(if $(filter default,$(SCENARIO)),docker/compose.yaml,build/docker/compose.$(SCENARIO).yaml)

.PHONY: docker-build docker-up docker-down

docker-build: $(RUN_STAMP)
	docker/build-image

DOCKER_KEYS     ?= $(abspath docker/keys)

docker-up: docker-build
	test "$(SCENARIO)" = default || $(BIN)/python docker/gen_compose.py --scenario $(SCENARIO) -o $(DOCKER_FILE)
	$(BIN)/zenflock keys init --out $(DOCKER_KEYS) --scenario $(SCENARIO)
	ZENFLOCK_KEYS_DIR=$(DOCKER_KEYS) ZENFLOCK_ROUTER_PORT=$(DOCKER_ROUTER_PORT) \
		$(DOCKER_COMPOSE) -f $(DOCKER_FILE) -p $(DOCKER_PROJECT) up -d
	@echo "watch: $(BIN)/zenflock-gcs --keys $(DOCKER_KEYS) --connect tls/127.0.0.1:$(DOCKER_ROUTER_PORT) watch"

docker-down:
	$(DOCKER_COMPOSE) -f docker/compose.yaml -p $(DOCKER_PROJECT) down --volumes --remove-orphans --timeout 3
