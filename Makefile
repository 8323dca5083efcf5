# opal-rs: `make demo` runs the main job on the embedded samples, `make test` runs the tests.
#
# Everything builds in the `ci` profile (release optimisations + debug assertions): the data
# work and the tests are far too slow unoptimised, and one profile compiles the tree once.

CARGO   ?= cargo
PROFILE ?= ci
BIN     := target/$(PROFILE)/opal-build
TRAIN   := target/$(PROFILE)/opal-train
OUT     ?= out
SAMPLES := samples
# Python with pyarrow + numpy for the interop tests and scripts/read_*.py, from PyPI.
VENV    := .venv
PYTHON  := $(VENV)/bin/python
# the demo's recurring inputs: central Karlsruhe (its extract and the region around the drive of
# KITTI raw 2011_09_26_drive_0005) and the shipped model
KA_OSM    := $(SAMPLES)/osm/ira_2011_09_26_drive_0005_sync.osm.pbf
KA_REGION := --origin 49.0113,8.4231 --bbox=-400,-400,400,400
MODEL     := $(SAMPLES)/models/opal-small-towns
SIM_TRAJ  := $(OUT)/sim/sequences/00/kitti_00.csv

.PHONY: all build demo test test-gpu vulkan bench clean

all: build

build:
	$(CARGO) build --profile $(PROFILE) --locked

$(PYTHON): scripts/requirements.txt
	python3 -m venv $(VENV)
	$(VENV)/bin/pip install --quiet --disable-pip-version-check -r scripts/requirements.txt
	touch $(PYTHON)

demo: build $(PYTHON)
	@mkdir -p $(OUT)
	@echo "== class mosaic of central Karlsruhe (buildings, landuse, roads)"
	$(BIN) tiles --osm $(KA_OSM) $(KA_REGION) \
	  --mosaic $(OUT)/karlsruhe_mosaic.png --preview $(OUT)/karlsruhe_preview.png
	@echo "== road database of central Karlsruhe: a tile every 1 m along roads"
	$(BIN) tiles --osm $(KA_OSM) $(KA_REGION) --db-inset 50 \
	  --out $(OUT)/karlsruhe_roads_db --mode db
	@echo "== training tiles along the KITTI 00 trajectory (roads only)"
	$(BIN) tiles --osm $(SAMPLES)/osm/ira_kitti_00.osm \
	  --trajectory $(SAMPLES)/kitti/kitti_00.csv --out $(OUT)/kitti00_train --mode train
	@echo "== road database around the start of KITTI 00 (the evaluation database)"
	head -4 $(SAMPLES)/kitti/kitti_00.csv > $(OUT)/kitti_00_start.csv
	$(BIN) tiles --osm $(SAMPLES)/osm/ira_kitti_00.osm --mode db \
	  --around $(OUT)/kitti_00_start.csv --margin 30 --out $(OUT)/kitti00_roads
	@echo "== training shards: the real KITTI 00 scans 0-2 (SemanticKITTI labels) + the tile databases"
	$(BIN) shards --tiles $(OUT)/kitti00_train --tiles $(OUT)/kitti00_roads --tiles $(OUT)/karlsruhe_roads_db \
	  --scans $(SAMPLES)/kitti --sequences 00 --trajectory $(SAMPLES)/kitti/kitti_00.csv \
	  --out $(OUT)/shards
	@echo "== a simulated labelled drive through central Karlsruhe (KITTI layout), with previews"
	$(BIN) simulate --osm $(KA_OSM) $(KA_REGION) --out $(OUT)/sim --seq 00 --drive 100 \
	  --preview $(OUT)/sim_preview --preview-every 25
	@echo "== localise the simulated drive: the shipped model (trained on 16 simulated towns, never on"
	@echo "   Karlsruhe) and the baselines, against the road database within 100 m of the drive"
	$(BIN) tiles --osm $(KA_OSM) $(KA_REGION) --db-inset 50 --mode db \
	  --around $(SIM_TRAJ) --margin 100 --out $(OUT)/karlsruhe_drive_db
	$(BIN) shards --tiles $(OUT)/karlsruhe_drive_db --scans $(OUT)/sim --sequences 00 \
	  --trajectory $(SIM_TRAJ) --out $(OUT)/sim_shards
	$(TRAIN) eval --methods opal,building1,building2,building-rms,scan-context --model $(MODEL) \
	  --shards $(OUT)/sim_shards --set eval-00-karlsruhe_drive_db --map $(OUT)/karlsruhe_drive_db --out $(OUT)/sim_eval
	@echo "== the same drive located from its scan files: the database described once (an index), then every scan"
	@echo "   against it (the same recall table as the evaluation's opal row)"
	rm -rf $(OUT)/karlsruhe_index  # an index refuses to take another network's place (a new MODEL)
	$(TRAIN) index --model $(MODEL) --tiles $(OUT)/karlsruhe_drive_db --out $(OUT)/karlsruhe_index
	$(TRAIN) locate --index $(OUT)/karlsruhe_index --model $(MODEL) \
	  --scans $(OUT)/sim --sequences 00 --trajectory $(SIM_TRAJ) --out $(OUT)/sim_located.geojson
	@echo "== the same drive tracked: a filter over the index's road graph, moved by the simulated poses and"
	@echo "   weighed by every scan's scores (single-scan and tracked figures side by side; picture track.png)"
	$(TRAIN) track --index $(OUT)/karlsruhe_index --model $(MODEL) --scans $(OUT)/sim --sequences 00 \
	  --poses $(OUT)/sim/sequences/00/poses.txt --calib $(OUT)/sim/sequences/00/calib.txt \
	  --trajectory $(SIM_TRAJ) --out $(OUT)/track
	@echo "== learning check: the small network overfits the 3 labelled pairs (loss, train top-1 per epoch)"
	rm -rf $(OUT)/run
	$(TRAIN) train --shards $(OUT)/shards --small --points-per-scan 8192 --batch-size 3 --epochs 70 \
	  --no-augment --train-top1 --out $(OUT)/run
	@echo "== evaluation on the road database, descriptors to Parquet"
	$(TRAIN) eval --model $(OUT)/run --shards $(OUT)/shards --set eval-00-kitti00_roads \
	  --map $(OUT)/kitti00_roads --out $(OUT)/eval
	$(TRAIN) embed --model $(OUT)/run --shards $(OUT)/shards --set eval-00-kitti00_roads \
	  --out $(OUT)/descriptors.parquet
	@echo "== read back with pyarrow"
	$(PYTHON) scripts/read_tiles.py $(OUT)/karlsruhe_roads_db --check
	$(PYTHON) scripts/read_tiles.py $(OUT)/kitti00_train --check
	$(PYTHON) -c "import pyarrow.parquet as pq; t = pq.read_table('$(OUT)/descriptors.parquet'); \
	  print(t.num_rows, 'descriptors of', t.schema.field('descriptor').type.list_size, 'floats')"
	@du -sh $(OUT)/sim $(OUT)/sim_shards $(OUT)/karlsruhe_roads_db $(OUT)/kitti00_train $(OUT)/kitti00_roads $(OUT)/shards $(OUT)/run

test: $(PYTHON)
	$(CARGO) clippy --profile $(PROFILE) --locked --all-targets -- -D warnings
	OPAL_PYTHON=$(abspath $(PYTHON)) $(CARGO) test --profile $(PROFILE) --locked

# The wgpu backend's tests (tests/integration/wgpu.rs) on the machine's default Vulkan adapter:
# a GPU where one has a driver, else Mesa's software Vulkan (lavapipe), installed by `vulkan`.
# A build of its own (--features wgpu) in target/wgpu, beside the flex build.
test-gpu: $(PYTHON) vulkan
	@if ! ldconfig -p | grep -q 'libvulkan\.so\.1'; then echo "test-gpu: skipped: no Vulkan loader"; else \
	  export XDG_RUNTIME_DIR=$${XDG_RUNTIME_DIR:-$$(mktemp -d)}; \
	  set -x; OPAL_PYTHON=$(abspath $(PYTHON)) CARGO_TARGET_DIR=target/wgpu $(CARGO) test --profile $(PROFILE) \
	  --locked --features wgpu --test integration gpu:: -- --test-threads 1; fi

# Mesa's Vulkan drivers (lavapipe among them) and the Vulkan loader: apt-get as root where the
# loader is missing; elsewhere a message (the tests then need a Vulkan driver of the machine's).
vulkan:
	@if ldconfig -p | grep -q 'libvulkan\.so\.1' && ls /usr/share/vulkan/icd.d/*.json >/dev/null 2>&1; then \
	  echo "vulkan: loader and drivers present ($$(ls /usr/share/vulkan/icd.d | tr '\n' ' '))"; \
	elif [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then \
	  apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1 \
	    || { apt-get update && apt-get install -y --no-install-recommends mesa-vulkan-drivers libvulkan1; }; \
	else \
	  echo "vulkan: no Vulkan loader or driver and no apt-get as root: install mesa-vulkan-drivers and libvulkan1"; \
	fi

bench: build
	scripts/bench-tiles.py
	scripts/bench-shards
	scripts/bench-simulate.py
	scripts/bench-train
	scripts/bench-baselines
	scripts/bench-locate
	scripts/bench-track

clean:
	rm -rf $(OUT) target/test-scratch $(VENV)
