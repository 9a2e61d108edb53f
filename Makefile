# Two commands: `make demo` and `make test`. Both create .venv and install the package first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: demo test test-slow bench bench-memory readme-numbers check-readme clean \
        report report-tables report-runs report-integrity report-consistency report-robustness \
        report-false-fix report-real-field report-planning report-resolution-sweep report-map-learning \
        report-map-chain

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[test]'
	@# compile the numba kernels and the bytecode now, so that the first run is as fast as the next ones
	$(PY) -m compileall -q rapins_grav
	$(PY) -c "import rapins_grav.ins.navigator_kernel as r, rapins_grav.gravity.interp as i, \
	          rapins_grav.ins.recursive_filters as f; r.warm(); i.warm(); f.warm()"
	touch $(STAMP)

# the 24 h survey end to end: the batch and online smoothers, and the figures, on two cores when a second one is free
# (the command returns when result.nc, summary.json and every figure are written; timing_s.breakdown in summary.json)
demo: $(STAMP)
	$(VENV)/bin/rapins-grav run scenarios/survey_lawnmower.toml --out out/survey_lawnmower

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q -m slow

bench: $(STAMP)
	$(VENV)/bin/rapins-grav bench

# rewrite the README's demo table and noise budget from a fresh demo run (after an intended change of the numbers)
readme-numbers: $(STAMP)
	$(PY) tests/test_readme.py --update

# compare the README's demo numbers and library snippet with a fresh run (also part of `make test`)
check-readme: $(STAMP)
	$(PY) -m pytest -q tests/test_readme.py

bench-memory: $(STAMP)   # peak RSS of one mission (default the 72 h transit); e.g. ARGS="--hours 720 --limit-gb 2"
	$(VENV)/bin/rapins-grav bench --memory $(ARGS)

# --- make report: regenerate every published table and figure of docs/ (hours of CPU; not part of `make test`) ---
# Tables go to out/report/*.md (paste them into the page that names the command), figures straight to docs/figures/.
# The steps, what they write and their approximate cost: docs/README.md, "make report".
RG  := $(VENV)/bin/rapins-grav
REP := out/report
FIG := docs/figures

report: report-tables report-runs report-integrity report-consistency report-robustness report-false-fix \
        report-real-field report-planning report-resolution-sweep report-map-learning \
        report-map-chain

report-tables: $(STAMP)
	mkdir -p $(REP)
	$(PY) -m rapins_grav.studies.paper > $(REP)/paper.md
	$(PY) -m rapins_grav.studies.resolution --out $(FIG)/map_resolution_error.png > $(REP)/resolution.md
	$(PY) -m rapins_grav.studies.gtsam_pitfall > $(REP)/gtsam_pitfall.md
	$(PY) -m rapins_grav.studies.real_field_report checks > $(REP)/real_field_checks.md

report-runs: $(STAMP)
	mkdir -p $(REP)/runs
	$(RG) run scenarios/survey_lawnmower.toml --quiet --out $(REP)/runs/survey_lawnmower
	cp $(REP)/runs/survey_lawnmower/fused_errors.png $(FIG)/survey_fused_errors.png
	cp $(REP)/runs/survey_lawnmower/track_map.png $(FIG)/survey_track_map.png
	cp $(REP)/runs/survey_lawnmower/gravity_profile.png $(FIG)/gravity_profile.png
	$(RG) run scenarios/paper_undamped.toml --quiet --out $(REP)/runs/paper_undamped
	cp $(REP)/runs/paper_undamped/attitude_errors.png $(FIG)/paper_undamped_attitude.png
	cp $(REP)/runs/paper_undamped/position_errors.png $(FIG)/paper_undamped_position.png
	$(RG) run scenarios/paper_damped.toml --quiet --out $(REP)/runs/paper_damped
	cp $(REP)/runs/paper_damped/attitude_errors.png $(FIG)/paper_damped_attitude.png
	cp $(REP)/runs/paper_damped/position_errors.png $(FIG)/paper_damped_position.png
	$(RG) run scenarios/transit_72h.toml --quiet --out $(REP)/runs/transit_72h
	cp $(REP)/runs/transit_72h/fused_errors.png $(FIG)/transit_fused_errors.png
	$(RG) run scenarios/racetrack_revisit.toml --quiet --out $(REP)/runs/racetrack_revisit
	cp $(REP)/runs/racetrack_revisit/fused_errors.png $(FIG)/racetrack_fused_errors.png
	$(RG) run scenarios/flat_abyssal_5min.toml --quiet --out $(REP)/runs/flat_abyssal_5min
	cp $(REP)/runs/flat_abyssal_5min/fused_errors.png $(FIG)/flat_abyssal_fused_errors.png
	$(RG) run scenarios/survey_lawnmower.toml --quiet --set faults.map_blunder_fraction=0.05 --out $(REP)/runs/survey_blunders
	cp $(REP)/runs/survey_blunders/map_screening.png $(FIG)/map_screening_demo.png
	$(RG) run scenarios/real_egm96_philippine_sea.toml --quiet --out $(REP)/runs/real_egm96_philippine_sea
	cp $(REP)/runs/real_egm96_philippine_sea/estimators.png $(FIG)/real_egm96_philippine_sea_estimators.png
	$(RG) map make --model egm96 --region 20 30 128 136 --spacing-arcmin 2 --out $(REP)/runs/egm96_ps.nc
	$(RG) map show $(REP)/runs/egm96_ps.nc --track $(REP)/runs/real_egm96_philippine_sea/result.nc --out $(FIG)/real_egm96_philippine_sea_map.png

report-integrity: $(STAMP)
	mkdir -p $(REP)
	$(RG) sweep scenarios/integrity_sweep.toml --workers 2 --quiet --out $(REP)/integrity_sweep
	$(PY) -m rapins_grav.studies.integrity_report $(REP)/integrity_sweep/sweep.nc --figure $(FIG)/integrity_nees.png > $(REP)/integrity_sweep.md
	$(RG) sweep scenarios/real_field_sweep.toml --workers 1 --quiet --out $(REP)/real_field_sweep
	$(PY) -m rapins_grav.studies.integrity_report $(REP)/real_field_sweep/sweep.nc --figure $(FIG)/real_field_integrity_nees.png > $(REP)/real_field_sweep.md
	$(RG) sweep scenarios/real_resolution_sweep.toml --workers 2 --quiet --out $(REP)/real_resolution_sweep
	$(PY) -m rapins_grav.studies.integrity_report $(REP)/real_resolution_sweep/sweep.nc > $(REP)/real_resolution_sweep.md

report-consistency: $(STAMP)
	mkdir -p $(REP)
	$(RG) sweep scenarios/consistency_sweep.toml --workers 2 --quiet --out $(REP)/consistency_sweep
	$(PY) -m rapins_grav.studies.consistency_report $(REP)/consistency_sweep/sweep.nc > $(REP)/consistency_sweep.md
	$(RG) sweep scenarios/revisit_sweep.toml --workers 2 --quiet --out $(REP)/revisit_sweep
	$(PY) -m rapins_grav.studies.consistency_report $(REP)/revisit_sweep/sweep.nc > $(REP)/revisit_sweep.md
	$(RG) sweep scenarios/do_no_harm_sweep.toml --workers 2 --quiet --out $(REP)/do_no_harm_sweep
	$(PY) -m rapins_grav.studies.consistency_report $(REP)/do_no_harm_sweep/sweep.nc > $(REP)/do_no_harm_sweep.md

report-robustness: $(STAMP)
	mkdir -p $(REP)
	$(PY) -m rapins_grav.studies.robustness --seeds 10 --workers 2 --out $(REP)/robustness > $(REP)/robustness.md
	$(PY) -m rapins_grav.studies.robustness --seeds 5 --cases clean_noscreen --set "gravity.area='abyssal_plain'" --out $(REP)/robustness_clean_abyssal > $(REP)/robustness_clean_abyssal.md
	$(PY) -m rapins_grav.studies.robustness --seeds 5 --cases clean_noscreen --set "gravity.area='seamount_chain'" --set gravity.map_resolution_arcmin=2 --out $(REP)/robustness_clean_seamount2 > $(REP)/robustness_clean_seamount2.md
	$(PY) -m rapins_grav.studies.robustness --seeds 5 --cases clean_noscreen --set "gravity.area='seamount_chain'" --set gravity.map_resolution_arcmin=5 --out $(REP)/robustness_clean_seamount5 > $(REP)/robustness_clean_seamount5.md

report-false-fix: $(STAMP)
	mkdir -p $(REP)
	$(PY) -m rapins_grav.studies.false_fix scan --seeds 1-30 > $(REP)/false_fix_scan.md
	$(PY) -m rapins_grav.studies.false_fix diagnose --seeds 9,13,14,4,12 > $(REP)/false_fix_diagnose.md
	$(PY) -m rapins_grav.studies.false_fix ins-mc --runs 100 > $(REP)/false_fix_ins_mc.md
	$(PY) -m rapins_grav.studies.false_fix evidence --seeds 1-30 > $(REP)/false_fix_evidence.md
	$(PY) -m rapins_grav.studies.false_fix evidence --seeds 1-6 --set 'gravity.area="seamount_chain"' > $(REP)/false_fix_evidence_seamount.md
	$(PY) -m rapins_grav.studies.false_fix evidence --seeds 1-6 --set 'gravity.area="philippine_sea_rough"' > $(REP)/false_fix_evidence_rough.md
	$(PY) -m rapins_grav.studies.false_fix scan --seeds 1-6 --set 'gravity.area="seamount_chain"' > $(REP)/false_fix_scan_seamount.md
	$(PY) -m rapins_grav.studies.false_fix diagnose --seeds 2,1 --set 'gravity.area="seamount_chain"' > $(REP)/false_fix_diagnose_seamount.md
	$(PY) -m rapins_grav.studies.false_fix scan --seeds 1-6 --set gravity.map_resolution_arcmin=5.0 > $(REP)/false_fix_scan_5min.md
	$(PY) -m rapins_grav.studies.false_fix diagnose --seeds 6,1 --set gravity.map_resolution_arcmin=5.0 > $(REP)/false_fix_diagnose_5min.md

report-real-field: $(STAMP)
	mkdir -p $(REP)
	$(PY) -m rapins_grav.studies.real_field_report runs --out $(REP)/real_field --figures > $(REP)/real_field_runs.md

report-planning: $(STAMP)
	mkdir -p $(REP)/planning
	$(RG) map make philippine_sea_rough --resolution-arcmin 0.25 --map-error-mgal 2 --map-error-corr-km 10 --seed 3 --out $(REP)/planning/ps_0.25.nc
	$(RG) map make philippine_sea_rough --resolution-arcmin 1 --map-error-mgal 2 --map-error-corr-km 10 --seed 3 --out $(REP)/planning/ps_1.nc
	$(RG) map make philippine_sea_rough --resolution-arcmin 5 --map-error-mgal 2 --map-error-corr-km 10 --seed 3 --out $(REP)/planning/ps_5.nc
	$(RG) map information $(REP)/planning/ps_0.25.nc $(REP)/planning/ps_1.nc $(REP)/planning/ps_5.nc --speed-m-s 5 --scenario scenarios/survey_lawnmower.toml --out $(REP)/planning/ps_info.nc --png > $(REP)/planning_information.md
	cp $(REP)/planning/ps_info.png $(FIG)/information_resolution.png
	$(RG) predict scenarios/survey_lawnmower.toml --seed 1 --out $(REP)/planning/predict_survey
	cp $(REP)/planning/predict_survey/prediction.png $(FIG)/survey_prediction.png
	$(RG) sweep scenarios/resolution_sweep.toml --runs 5 --workers 2 --quiet --out $(REP)/planning/resolution_sweep_5
	$(PY) -m rapins_grav.studies.prediction_check $(REP)/planning/resolution_sweep_5 > $(REP)/prediction_check.md
	$(PY) -m rapins_grav.studies.planned_transit --runs 20 --workers 2 --out $(REP)/planned_transit > $(REP)/planned_transit.md
	cp $(REP)/planned_transit/planned_transit.png $(FIG)/planned_transit.png

report-resolution-sweep: $(STAMP)
	mkdir -p $(REP)
	$(RG) sweep scenarios/resolution_sweep.toml --workers 2 --quiet --out $(REP)/resolution_sweep
	$(PY) -m rapins_grav.studies.sweep_report $(REP)/resolution_sweep/sweep.nc > $(REP)/resolution_sweep.md

report-map-learning: $(STAMP)
	mkdir -p $(REP)
	$(PY) -m rapins_grav.studies.map_learning --seeds 1-4 --out $(REP)/map_learning --figure $(FIG)/map_learning.png > $(REP)/map_learning.md

report-map-chain: $(STAMP)
	mkdir -p $(REP)
	$(PY) -m rapins_grav.studies.map_chain --seeds 1-10 --out $(REP)/map_chain --figure $(FIG)/map_chain.png > $(REP)/map_chain.md

clean:
	rm -rf out .pytest_cache
