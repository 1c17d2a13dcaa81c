#!/usr/bin/env bash
# Reproduces every committed benchmark output (run from the repository root or this folder; ~40 min on 2 cores,
# plus ~100 min for the Q-REG* trainings at the end).
set -euo pipefail
cd "$(dirname "$0")"
python frame_quality.py > results_frame_quality.md
python quadric_fit_numerics.py > results_quadric_fit_numerics.md
python scoring_speed.py > results_scoring_speed.md
python lo_threshold_sweep.py > results_lo_threshold_sweep.md
python real_pairs.py --stages --methods q,qreg --ratios 0.05,0.02,0.01,0.005,0.003,0.002 > results_real_pairs.md
OUT=/tmp/bench_out bash bench_datasets.sh > results_bench_datasets.md
# peers as their users run them (docs/peers.md): given correspondences, then raw scans -> pose
python real_pairs.py --ratios 0.05 --stages --methods qreg,open3d-ransac-50k,open3d-ransac-1k,kiss-matcher \
  > results_peers.md
python peers.py > results_peers_raw.md
ALL="qreg;q;qreg-pca;qreg-pcd;ransac-1k;ransac-50k;rl;wk;icp;sc2pcr;lgr;kiss-matcher"
python real_pairs.py --ratios "" --methods "$ALL;open3d-ransac-50k;open3d-ransac-1k" > results_estimators_fpfh.md
python real_pairs.py --ratios 0.05,0.01 --no-fpfh --methods "$ALL;open3d-ransac-50k;open3d-ransac-1k" \
  > results_estimators_gt.md
python speed.py > results_speed.md
# the raw-scan front end (docs/speed-frontend.md): the FPFH and learned keypoint caps, the curvature orientation
python keypoint_cap.py --caps 20000,10000,7000,5000,3500 > results_keypoint_cap.md
python orientation_speed.py > results_orientation_speed.md
python neighbour_ties.py > results_neighbour_ties.md
# quality (issue 12, docs/quality.md): the two-point and anchored LO steps, the FPFH front end
(echo '<!-- python benchmarks/real_pairs.py --methods "qreg;qreg:two_point=off;qreg:two_point=off,lo_anchored=0" --ratios 0.05,0.02,0.01,0.005,0.003,0.002 --stages   (issue 12, docs/quality.md; 2-core machine shared with other jobs: times are noisy, compare rows of one setting) -->'; echo
 python real_pairs.py --methods "qreg;qreg:two_point=off;qreg:two_point=off,lo_anchored=0" \
   --ratios 0.05,0.02,0.01,0.005,0.003,0.002 --stages) > results_quality.md
python two_point.py --ratios 0.05,0.005,0.003,0.002 --sweep 64,128,256,512 \
  --methods "qreg:two_point=off;qreg;qreg:two_point=neighbours;qreg:two_point=anchors,two_point_below=inf"
python fpfh_front_end.py > results_fpfh_front_end.md
python trust_suite.py > results_trust_suite.md
# Q-REG*: 3 seeds x 4 training configurations (800 CPU steps each, ~8 min; the preprocessing is cached), then the
# table on the held-out pairs (needs torch: pip install -e "..[torch]")
for kind in base qreg qreg_gamma05 qreg_correct; do
  for seed in 0 1 2; do
    qreg3d train --config ../configs/matcher_$kind.json --seed $seed --out runs/$(echo $kind | sed 's/_gamma05/05/; s/_correct/c/')-s$seed
  done
done
python learned_matcher.py --runs runs > results_learned_matcher.md
python learned_matcher.py --runs runs --weighted > results_learned_matcher_weighted.md
