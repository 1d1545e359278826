# The README's two commands: `make run` and `make test`. Both install what is missing
# (Debian 12 packages, idempotent), build in Release, then run.
BUILD_DIR ?= build
JOBS ?= $(shell nproc)
SCENE ?= examples/standard.json
OUT ?= out/standard

# Build and test dependencies, all from Debian.
PACKAGES := cmake make g++ pkg-config nlohmann-json3-dev libcli11-dev libgtest-dev libcairo2-dev libsqlite3-dev libzmq3-dev cppzmq-dev libcpp-httplib-dev libssl-dev libspdlog-dev libeigen3-dev libxxhash-dev libboost-dev libvalijson-dev prometheus-cpp-dev libjs-dygraphs
# What only the tests need beyond that: meshio reads snapshot.vtu back; openssl makes the
# TLS tests' throwaway CA; clang and its libFuzzer runtime (a recommendation of clang's, so
# named) build the fuzz targets (fuzz/).
FUZZ_PACKAGES := clang libclang-rt-14-dev
TEST_PACKAGES := python3-meshio python3-zmq python3-matplotlib python3-websocket chromium openssl prometheus $(FUZZ_PACKAGES)
SUDO := $(shell [ "$$(id -u)" -eq 0 ] || echo sudo)

.PHONY: fuzz fuzz-build fuzz-ci kill-campaign bench worker-load vs-lammps accuracy stability coverage slow-modes bench-instructions finite-size threshold threshold-reflow all deps configure build tools run run-offline test clean validation validation-quick

# $(call install-missing,PACKAGES): installs the Debian packages of the list that are missing.
install-missing = missing=""; for p in $(1); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get update -q && \
	  $(SUDO) env DEBIAN_FRONTEND=noninteractive apt-get install -y -q --no-install-recommends $$missing; \
	fi


all: build

deps:
	@$(call install-missing,$(PACKAGES))

configure: deps
	cmake -S . -B $(BUILD_DIR) -DCMAKE_BUILD_TYPE=Release $(CMAKE_ARGS)

# Everything: libraries, daemon, CLI, tests and benchmarks (what `make test` needs).
build: configure
	cmake --build $(BUILD_DIR) -j $(JOBS)

# Only what `make run` runs: the daemon and the CLI.
tools: configure
	cmake --build $(BUILD_DIR) -j $(JOBS) --target shearcelld shearcelld-worker shearcell

# `make run`: shearcelld on loopback (free ports, a scratch data root), SCENE submitted with the
# CLI and followed live to its end, its result printed and fetched into OUT; the daemon is
# stopped (SIGTERM, waited for) however that ends, Ctrl-C included.
run: tools
	@root=$$(mktemp -d); pid=; \
	stop() { \
	  if [ -n "$$pid" ] && kill -0 "$$pid" 2>/dev/null; then kill -TERM "$$pid"; wait "$$pid" || true; fi; \
	  rm -rf "$$root"; \
	}; \
	trap 'stop' EXIT; trap 'exit 130' INT TERM; \
	$(BUILD_DIR)/server/shearcelld --data-root "$$root/data" --bind 127.0.0.1 --http-port 0 \
	  --zmq-control-port 0 --zmq-data-port 0 --zmq-snapshot-port 0 \
	  --ports-file "$$root/ports.json" 2> "$$root/shearcelld.log" & pid=$$!; \
	i=0; while [ ! -f "$$root/ports.json" ]; do \
	  if ! kill -0 "$$pid" 2>/dev/null || [ $$i -ge 300 ]; then \
	    echo "shearcelld did not start:"; cat "$$root/shearcelld.log"; exit 1; \
	  fi; i=$$((i + 1)); sleep 0.1; \
	done; \
	server=tcp://127.0.0.1:$$(sed -n 's/.*"zmq_control": *\([0-9]*\).*/\1/p' "$$root/ports.json"); \
	echo "shearcelld (pid $$pid) listening at $$server, data root $$root"; \
	$(BUILD_DIR)/client/shearcell submit $(SCENE) --wait --server "$$server" > "$$root/result.txt"; \
	status=$$?; cat "$$root/result.txt"; \
	id=$$(head -n 1 "$$root/result.txt"); \
	if [ -n "$$id" ]; then $(BUILD_DIR)/client/shearcell fetch "$$id" --out $(OUT) --server "$$server" || status=4; fi; \
	exit $$status

# The same scene in this process, without the daemon.
run-offline: tools
	$(BUILD_DIR)/client/shearcell simulate $(SCENE) --out $(OUT)

test: build
	@$(call install-missing,$(TEST_PACKAGES))
	cd $(BUILD_DIR) && ctest --output-on-failure -j $(JOBS) --timeout 600
	@$(MAKE) --no-print-directory fuzz-ci

# The libFuzzer targets (fuzz/README.md): a clang build of the readers alone, in FUZZ_DIR, with
# the main build's core library. Corpora grow under FUZZ_DIR/corpus and are kept; an input
# that breaks an invariant is kept under FUZZ_DIR/crashes and fails the target.
FUZZ_DIR ?= $(BUILD_DIR)/fuzz
FUZZ_TARGETS := scene_reader control_patch zmq_envelope
FUZZ_RUNS ?= 1000000
FUZZ_SECONDS ?= 20
fuzz-build: configure
	@$(call install-missing,$(FUZZ_PACKAGES))
	cmake --build $(BUILD_DIR) -j $(JOBS) --target shearcell_core
	cmake -S fuzz -B $(FUZZ_DIR) -DCMAKE_CXX_COMPILER=clang++ \
	  -DSHEARCELL_CORE_LIBRARY=$(abspath $(BUILD_DIR))/core/libshearcell_core.a > /dev/null
	cmake --build $(FUZZ_DIR) -j $(JOBS)
	/usr/bin/python3 fuzz/seeds.py $(FUZZ_DIR)

# `make fuzz`: each target for FUZZ_RUNS inputs, one after the other (`make -j2 fuzz`: two at
# once).
fuzz: $(addprefix fuzz-run-,$(FUZZ_TARGETS))
fuzz-run-%: fuzz-build
	@fuzz/run.sh $(FUZZ_DIR) $* -runs=$(FUZZ_RUNS)

# What `make test` adds: every target for FUZZ_SECONDS, all at once.
fuzz-ci: fuzz-build
	@echo "fuzzing each target for $(FUZZ_SECONDS) s"
	@pids=""; for t in $(FUZZ_TARGETS); do \
	  fuzz/run.sh $(FUZZ_DIR) $$t \
	    -max_total_time=$(FUZZ_SECONDS) & pids="$$pids $$!"; \
	done; status=0; for p in $$pids; do wait $$p || status=1; done; exit $$status

clean:
	rm -rf $(BUILD_DIR)

# The container image (docs/scale-out.md): built from the sources with docker, podman or
# buildah, not from BUILD_DIR, and slow (a full Release build inside), so not part of `test`.
IMAGE ?= shearcell
.PHONY: image image-smoke
image:
	docker/build.sh $(IMAGE)
image-smoke:
	docker/smoke-test.sh $(IMAGE)

# The paper's sweep (validation/sweep.py) and its report (validation/analyze.py): numpy, scipy
# and matplotlib from Debian, run with Debian's interpreter, which sees those packages.
VALIDATION_PACKAGES := python3-numpy python3-scipy python3-matplotlib
VALIDATION_PYTHON ?= /usr/bin/python3
validation: tools
	@$(call install-missing,$(VALIDATION_PACKAGES))
	$(VALIDATION_PYTHON) validation/sweep.py
	$(VALIDATION_PYTHON) validation/analyze.py validation/out/full/results.json --doc docs/validation.md --figures docs/figures/validation

validation-quick: tools
	@$(call install-missing,$(VALIDATION_PACKAGES))
	$(VALIDATION_PYTHON) validation/sweep.py --quick
	$(VALIDATION_PYTHON) validation/analyze.py validation/out/quick/results.json --doc docs/validation-quick.md --figures docs/figures/validation-quick

# The kill -9 campaign (validation/README.md): shearcelld killed at random moments while it
# runs small scenes; no run may be lost, every result must equal `shearcell simulate`'s.
# KILL_CAMPAIGN_ARGS: e.g. --seed 1414 to repeat a campaign, --kills 100.
KILL_CAMPAIGN_ARGS ?=
kill-campaign: tools
	/usr/bin/python3 validation/kill_campaign.py --build $(BUILD_DIR) $(KILL_CAMPAIGN_ARGS)

# The daemon's limit in worker traffic (docs/scale-out.md, "Limits"): fake workers on its worker
# socket, no simulation; minutes, a measurement, not a test. WORKER_LOAD_ARGS: e.g. --plan 10:500.
WORKER_LOAD_ARGS ?=
worker-load: tools
	@$(call install-missing,python3-zmq)
	/usr/bin/python3 bench/worker_socket_load.py --daemon $(BUILD_DIR)/server/shearcelld $(WORKER_LOAD_ARGS)

# Speed (bench/, docs/performance.md) and the trade against accuracy (docs/accuracy.md) and
# stability (docs/stability.md): measurements, not tests.
BENCH_PACKAGES := libbenchmark-dev
bench: deps
	@$(call install-missing,$(BENCH_PACKAGES))
	cmake -S . -B $(BUILD_DIR) -DCMAKE_BUILD_TYPE=Release $(CMAKE_ARGS)
	cmake --build $(BUILD_DIR) -j $(JOBS) --target bench_scene bench_stages core_latency monitor_rates
	$(BUILD_DIR)/bench/bench_stages --benchmark_repetitions=3 --benchmark_report_aggregates_only=true
	$(BUILD_DIR)/bench/bench_scene --threads 1,2 --json $(BUILD_DIR)/bench-scene.json
	$(BUILD_DIR)/bench/core_latency || echo "core_latency: skipped (it needs two cores)"
	$(BUILD_DIR)/bench/monitor_rates

vs-lammps:
	bench/vs_lammps.sh --physics

accuracy: tools
	@$(call install-missing,$(VALIDATION_PACKAGES))
	$(VALIDATION_PYTHON) validation/accuracy.py

stability: tools
	$(VALIDATION_PYTHON) validation/stability.py --binary $(BUILD_DIR)/client/shearcell

# Are the error bars honest? 30 replicas of a 400-grain scene at I_g = 0.01, 0.1, 0.3: the
# fractions within one and two reported errors of the replica mean (docs/coverage.md; about
# 8 CPU minutes). Standard library only.
coverage: tools
	$(VALIDATION_PYTHON) validation/coverage.py --cli $(BUILD_DIR)/client/shearcell

# Instructions and cache misses per particle-step under valgrind's callgrind (bench/instructions.sh,
# docs/performance.md): the step's cost without the machine's noise, tracked per change.
bench-instructions: deps
	@$(call install-missing,valgrind)
	bench/instructions.sh --json $(BUILD_DIR)/instructions.json

# What one run cannot see: 6 runs of 2000 strain at I_g = 0.3, the true error of shorter
# averages against single-run estimators (docs/coverage.md "Slow modes"; about 5 CPU
# minutes). Needs numpy.
slow-modes: tools
	/usr/bin/python3 validation/slow_modes.py --cli $(BUILD_DIR)/client/shearcell

# mu* and nu against the cell length and height, 3 seeds, I_g = 0.01, 0.1, 0.3, and taller
# cells at the same measured I
# (docs/finite-size.md; about 40 CPU minutes). Standard library only.
finite-size: tools
	$(VALIDATION_PYTHON) validation/finite_size.py --cli $(BUILD_DIR)/client/shearcell

# The flow threshold under stress control (issue 18): mu_start and mu_stop of S/P ramps against
# the rate, mu, e and the cell, the velocity-controlled mu*_min of the same cells, constant S/P
# against that law, the creep rate (docs/threshold.md, docs/figures/threshold/; about 35 CPU
# minutes, niced, 2 jobs). Needs numpy and matplotlib.
threshold: tools
	/usr/bin/python3 validation/threshold.py --cli $(BUILD_DIR)/client/shearcell

# The same cell ramped up again after it flowed and jammed, on one daemon run by a live
# control change (docs/threshold.md, "After a flow"; about 6 CPU minutes on 2 cores).
threshold-reflow: tools
	/usr/bin/python3 validation/threshold_reflow.py --daemon $(BUILD_DIR)/server/shearcelld --seeds 1,2,3,4,5,6 --rate 1e-4
	/usr/bin/python3 validation/threshold_reflow.py --daemon $(BUILD_DIR)/server/shearcelld --seeds 1,2,3,4,5,6 --rate 3e-4

# The headless Slurm sweep's throughput (bench/slurm_array.sh, docs/slurm-sweep.md): 8 short
# standard runs as a job array on the localhost cluster against one after another. Root.
.PHONY: slurm-bench
slurm-bench: tools
	bench/slurm_array.sh $(BUILD_DIR)

# The executors' throughput (bench/executor_throughput.py, docs/scale-out.md): 8 short
# standard runs through a slurm (or process) daemon against one after another on a threads
# daemon, in pairs. The slurm executor needs the localhost cluster (tests/cluster/slurm-up.sh).
EXECUTOR_BENCH_ARGS ?= --executor slurm --runs 8 --strain 2 --pairs 2
.PHONY: executor-bench
executor-bench: tools
	/usr/bin/python3 bench/executor_throughput.py --build $(BUILD_DIR) $(EXECUTOR_BENCH_ARGS)
