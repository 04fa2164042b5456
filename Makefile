# zenflock: two commands do everything on a fresh clone.
#   make run   - the main job (simulated formation flight, report folder with plots)
#   make test  - the whole test suite
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out/run

.PHONY: run test bench paper lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test]'
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/zenflock up --out $(OUT)

paper: $(STAMP)
	$(BIN)/zenflock paper --out out/paper

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf out .pytest_cache

bench: $(STAMP)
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

docker-build: $(STAMP)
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
