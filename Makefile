# omnipilot — the two commands a fresh machine needs are `make run` and `make test`.
# Everything else installs itself: missing system packages come from apt-get.

CARGO    ?= cargo
CONFIG   ?= models/wander.toml
OUT      ?= out/run
DURATION ?= 60
# System packages the build needs (Debian names). serialport is built without libudev;
# the v4l crate (V4L2 capture, cargo feature `v4l`, on by default) runs bindgen, which needs
# libclang.
APT_PACKAGES ?= libclang-dev

.PHONY: all deps build run test bench bench-data clean

all: build

deps:
	@command -v $(CARGO) >/dev/null || { echo "cargo not found: install Rust with rustup (https://rustup.rs)"; exit 1; }
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && $$SUDO apt-get install -y -qq $$missing; \
	fi

build: deps
	$(CARGO) build --release

# Drives the simulated Pioneer in the office world for $(DURATION) s over the real ARCOS path
# (in-process simulator on a pseudo-terminal) and writes $(OUT)/trajectory.svg and summary.json.
run: build
	./target/release/omnipilot run --config $(CONFIG) --out $(OUT) --duration-s $(DURATION)

# Unit and integration tests on two threads, then every criterion bench once in test mode
# (criterion's own harness takes no libtest flags, so benches run in a second invocation).
test: deps
	$(CARGO) test --lib --bins --tests -- --test-threads=2
	$(CARGO) test --bench '*'

# Every criterion bench. `OMNIPILOT_FRAMES=file.mcap make bench` runs the perception bench
# on that recording's /camera/image frames instead of benches/data/frames.mcap.
bench: deps
	$(CARGO) bench

# Re-renders the committed perception bench recording (30 simulated frames, seed 1).
bench-data: deps
	$(CARGO) run -- bench-data --out benches/data/frames.mcap --seed 1

clean:
	$(CARGO) clean
	rm -rf out
