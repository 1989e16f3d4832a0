#!/bin/bash
# own-dataset speed benchmark (issue 27): generate, pure decode, srpo-score fit+score
set -x
cd "$(git rev-parse --show-toplevel)"
PY=.venv/bin/python
export PYTHONPATH=.:tests HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 OMP_NUM_THREADS=2
B=outputs/own_bench; rm -rf $B; mkdir -p $B
uptime > $B/uptime_start.txt
/usr/bin/time -v $PY tests/real_dataset_fixture.py $B/robot50 --episodes=50 --frames=400 > $B/gen.log 2> $B/gen.err
$PY -m srpo_lerobot.scripts.label --dataset.root=$B/robot50 --success="[$(seq -s, 0 2 48)]" --failure="[$(seq -s, 1 2 49)]" > $B/label.log 2>&1
uptime > $B/uptime_decode.txt
$PY bench/own_dataset_decode.py $B/robot50 > $B/decode.json 2> $B/decode.err
uptime > $B/uptime_score.txt
( while sleep 30; do uptime >> $B/uptime_during_score.txt; done ) & UP=$!
/usr/bin/time -v $PY -m srpo_lerobot.scripts.score --dataset.root=$B/robot50 --dataset.camera=image --encoder.type=world_model --encoder.image_size=96 --output_dir=$B/out --seed=0 > $B/score.log 2> $B/score.err
kill $UP
uptime > $B/uptime_end.txt
$PY bench/own_dataset_speed_report.py $B > bench/results/own_dataset_speed.json
echo done > $B/DONE
