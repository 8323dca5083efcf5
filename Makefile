# opal-rs: `make demo` runs the main job on the embedded samples, `make test` runs the tests.
#
# Everything builds in the `ci` profile (release optimisations + debug assertions): the data
# work and the tests are far too slow unoptimised, and one profile compiles the tree once.

CARGO   ?= cargo
PROFILE ?= ci
BIN     := target/$(PROFILE)/opal-build
OUT     ?= out

.PHONY: all build demo test bench clean

all: build

build:
	$(CARGO) build --profile $(PROFILE) --locked

demo: build
	@mkdir -p $(OUT)
	$(BIN) tiles --osm samples/osm/ira_2011_09_26_drive_0005_sync.osm.pbf \
	  --origin 49.0113,8.4231 --bbox=-400,-400,400,400 \
	  --mosaic $(OUT)/karlsruhe_mosaic.png --preview $(OUT)/karlsruhe_preview.png

test:
	$(CARGO) test --profile $(PROFILE) --locked

bench: build
	scripts/bench-tiles

clean:
	rm -rf $(OUT) target/test-scratch
