# A CI job that fails when a lab's own servo method regresses on the paper's real experiments.
# Copy it to .github/workflows/twin-gate.yml of your fork of the twin (docs/ci.md walks through it).
# It installs the twin as the README says, registers the method plug-in in examples/ (here the
# example dhpvs-lm; yours: your package's path and method name), replays the experiments with
# small settings, gates the outcome of every (experiment, method) cell against the committed
# baseline (twin replay --expect), and uploads the JUnit file and the recordings as artifacts.
# tests/test_ci_workflow.py runs these steps locally.
name: twin-gate
on: [push, pull_request]

jobs:
  gate:
    runs-on: ubuntu-latest
    timeout-minutes: 30
    env:
      OPENBLAS_NUM_THREADS: "1"
      PLUGIN: examples/twin-method-example   # the plug-in package to register
      METHOD: dhpvs-lm                        # its method name (the entry point's name)
      EXPERIMENTS: "1,2,3"                    # real experiments to replay (1..6, a list, or all)
      WIDTH: "64"                             # px per lens (the experiments' own: 160)
      MAX_ITER: "200"                         # iteration budget per run (the experiments' own: 600)
      BASELINE: examples/ci/baseline.json     # replay.json of the last good run, committed
      OUT: out/ci
    steps:
      - uses: actions/checkout@v4
      - uses: actions/setup-python@v5
        with:
          python-version: "3.11"
      - name: Install the twin (README quick start)
        run: |
          python3 -m venv .venv && . .venv/bin/activate && pip install -q -e .
          echo "$PWD/.venv/bin" >> "$GITHUB_PATH"
      - name: Register the method plug-in
        run: |
          pip install -q -e "$PLUGIN"
          python -c "import sys, twin.methods as m; sys.exit(0 if '$METHOD' in m.names() else 'not registered: $METHOD')"
      - name: Gate the method against its baseline
        run: |
          twin replay "$EXPERIMENTS" --method "$METHOD" --width "$WIDTH" --max-iter "$MAX_ITER" --out "$OUT" \
            --expect "$BASELINE" --junit "$OUT/junit.xml"
      - name: Upload the JUnit file and the recordings
        if: always()
        uses: actions/upload-artifact@v4
        with:
          name: twin-gate
          path: |
            ${{ env.OUT }}/junit.xml
            ${{ env.OUT }}/replay.md
            ${{ env.OUT }}/replay.json
            ${{ env.OUT }}/*/recording.rrd
            ${{ env.OUT }}/*/summary.json
