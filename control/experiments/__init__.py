"""The paper's experiments as a library, one module per concern; import from the module that holds a name.

    variants    what a variant is (Stage, VARIANTS: architecture + curriculum), shared_stages, and the variant
                lists of the grid, Table 1 and the real-detector evaluation (GRID, TABLE1, EVALUATED)
    presets     the learner's presets (RLPreset, PRESET_CONFIGS), ``--set`` overrides (apply_settings) and
                their checks (coerce_setting: the one reader of a value, for every section), the LoopConfig each
                stage trains with
    runs        the run folders (<root>/rl/<variant>[+<tag>]/seed<k>/<stage>): run names, stage_dir, the
                stage records, which policy a stage holds, the simulated detector a run trained with;
                ExperimentError and user_errors
    curriculum  one stage's trainer (build_stage), make_agent and the observation layouts, load_policy,
                train_curriculum
    evaluation  policies with the real / simulated / calibrated detector in the loop, GIFs, eval.json, Table 1
    eye         whether an eye learned: first detection, steps detected, visible fraction, estimate error and
                camera travel of an evaluation's episodes, on all and on hidden-start scenes
    stats       the two-level test of a difference (seeds, and scenes paired across runs) and the seeds that
                would decide it
    claims      the paper's claims judged from the runs (Welch interval over seeds, verdicts)
    compare     two sets of evaluations of the same policies, episode by episode on the same scenes (the
                paired bootstrap), and two runs' evaluations side by side
    grid        the grid's (variant, seed) cells one after the other or as Ray tasks, retries, grid.json and
                the hours the grid takes on N cores
    export      the small results of the runs into an export folder and back, stages borrowed between variants
    figures     Fig. 2 from the training curves, the eye figure from the evaluations
    paper       run_paper: the grid trained, evaluated, aggregated and exported (`make paper`, `make pipeline`)
    registry    every stage's preset in one place: preset(name) -> Preset (dataset, detector, rl, eval), one
                ``--set SECTION.FIELD=VALUE`` for every section (dedicated flags as Flag aliases), the lines of
                `make show-preset`
    docs        the generated pages (docs/results.md, docs/benchmarks.md, the README's result tables) from the
                files under results/ (`make docs`)

Imports go one way, no cycle: presets and runs build on variants; curriculum on those three; evaluation on
curriculum; claims, figures and compare on evaluation; export on grid; paper on all of them; registry on presets
and evaluation (and on data/ and perception/ for the dataset's and the detector's presets). ``pipelines/`` wires
them to the command line.
"""
