# The README's two commands: `make run` and `make test`. Both install what is missing
# (Debian 12 packages, idempotent), build in Release, then run.
BUILD_DIR ?= build
JOBS ?= $(shell nproc)
SCENE ?= examples/standard.json
OUT ?= out/standard

# Build and test dependencies, all from Debian.
PACKAGES := cmake make g++ pkg-config nlohmann-json3-dev libcli11-dev libgtest-dev libcairo2-dev libsqlite3-dev libzmq3-dev cppzmq-dev libcpp-httplib-dev libspdlog-dev
SUDO := $(shell [ "$$(id -u)" -eq 0 ] || echo sudo)

.PHONY: all deps build run test clean validation validation-quick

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

build: deps
	cmake -S . -B $(BUILD_DIR) -DCMAKE_BUILD_TYPE=Release
	cmake --build $(BUILD_DIR) -j $(JOBS)

run: build
	$(BUILD_DIR)/client/shearcell simulate $(SCENE) --out $(OUT)

test: build
	cd $(BUILD_DIR) && ctest --output-on-failure -j $(JOBS) --timeout 600

clean:
	rm -rf $(BUILD_DIR)

# The paper's sweep (validation/sweep.py) and its report (validation/analyze.py): numpy, scipy
# and matplotlib from Debian, run with Debian's interpreter, which sees those packages.
VALIDATION_PACKAGES := python3-numpy python3-scipy python3-matplotlib
VALIDATION_PYTHON ?= /usr/bin/python3
validation: build
	@$(call install-missing,$(VALIDATION_PACKAGES))
	$(VALIDATION_PYTHON) validation/sweep.py
	$(VALIDATION_PYTHON) validation/analyze.py validation/out/full/results.json --doc docs/validation.md --figures docs/figures/validation

validation-quick: build
	@$(call install-missing,$(VALIDATION_PACKAGES))
	$(VALIDATION_PYTHON) validation/sweep.py --quick
	$(VALIDATION_PYTHON) validation/analyze.py validation/out/quick/results.json --doc docs/validation-quick.md --figures docs/figures/validation-quick
