# wavjax: the two set-up commands of the README.
#   make demo   set up (apt + .venv), solve and render the default scene into runs/demo/
#   make test   set up, then run the whole test suite
#   make test-fast  the unit tests of the bottom layers, display and I/O (no solver-level study), under a minute
PY := .venv/bin/python
export PYOPENGL_PLATFORM := osmesa

.PHONY: setup demo test test-fast lint bench figures

# Unit tests of basis, quadrature, geometry, scene, I/O, display, visibility, layering; tests marked solve (a
# converged solve of a whole scene) run in make test only.
FAST_TESTS := tests/test_basis.py tests/test_quadrature.py tests/test_geometry.py tests/test_scene.py \
	tests/test_config.py tests/test_layering.py tests/test_culling.py tests/test_ray.py tests/test_gl_visibility.py \
	tests/test_hierarchy.py tests/test_discontinuity_split.py tests/test_discontinuity_pushpull.py \
	tests/test_discontinuity_events.py tests/test_display.py tests/test_radiance.py tests/test_mesh.py \
	tests/test_office.py tests/test_export.py tests/test_shooting.py tests/test_solution.py tests/test_visibility_backends.py

setup:
	@bash scripts/bootstrap.sh

demo: export WAVJAX_REFERENCE := 0
demo: setup
	$(PY) -m wavjax solve configs/demo.toml --out runs/demo --render
	@echo "outputs: runs/demo/render.png (shaded; render.exr the linear float image), runs/demo/radiosity_*.png (false colour + mesh), runs/demo/summary.json"

test: setup
	$(PY) -m pytest -q -ra --durations=25

test-fast: setup
	$(PY) -m pytest -q -ra -m "not slow and not solve" $(FAST_TESTS)

lint: setup
	.venv/bin/ruff check . && .venv/bin/ruff format --check .

figures: setup
	$(PY) experiments/render_gallery.py
	for c in configs/experiments/errtime_*.toml; do $(PY) experiments/error_vs_time.py $$c --quiet || exit 1; done
	$(PY) experiments/stability.py configs/experiments/stability.toml
	$(PY) -m paper_repro all

bench: setup
	for b in benchmarks/bench_*.py; do $(PY) $$b || exit 1; done
