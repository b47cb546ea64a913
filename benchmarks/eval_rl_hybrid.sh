#!/usr/bin/env bash
# Issue #6 on the HYBRID plant of the sample data: Table 5 (WLTC comparison over 3 seeds), Table 6
# (state disturbance), Table 4 (tau sweep), the batched-vs-paper-setting training comparison (issue
# point 7) and the Fig. 16 algorithms. Every number in phevcal/control/README.md's second-session
# section comes from these commands (JSON under $OUT, one file per step).
#
#   OMP_NUM_THREADS=1 bash benchmarks/eval_rl_hybrid.sh [STAGE ...]
#   stages: plant t5-train t5-eval t6 tau tau-seeds p7 fig16 fig16-seeds full ckpt summary
#   (default: all, in that order; fig16-seeds needs t5-train at EP=64 for TD3's seeds 1, 2)
#   budgets: EP (Table 5/6, 128), TAU_EP (128), P7_EP (16), F16_EP (64); F16_ALGOS (td3 ddpg dqn ppo);
#   seeds: NOISE_SEED (t6, 0), P7_SEED (p7, 0); FULL_EP (full, 500), FULL_SEEDS (full, "0"; e.g. "0 1 2"),
#   FULL_STRATS (full's evaluate, rl-ecms); P7_CKPT (p7 paper run's checkpoint interval, 4), P7_PARTS (p7, "batched paper eval")
#
# PHEVCAL_HOME (default /tmp/h6/home) holds the artifacts; OUT (default /tmp/h6/out) the JSON.
# One heavy process at a time; measured on a loaded 2-core machine.
set -euo pipefail
export PHEVCAL_HOME=${PHEVCAL_HOME:-/tmp/h6/home}
export OMP_NUM_THREADS=${OMP_NUM_THREADS:-1} MKL_NUM_THREADS=${MKL_NUM_THREADS:-1}
OUT=${OUT:-/tmp/h6/out}
mkdir -p "$PHEVCAL_HOME" "$OUT"
cd "$(dirname "$0")/.."
PLANT=sample-hybrid
EP=${EP:-128}                      # Table 5 / 6 episode budget per agent (NEDC)
TD="--n-envs 16 --decision-s 5 --gradient-steps 4 --soc0-spread 0.05 --n-steps 20"
SEL="--val-cycles udds,hwfet --checkpoint-every 16"
STAGES=${*:-plant t5-train t5-eval t6 tau tau-seeds p7 fig16 fig16-seeds full ckpt summary}

timed() {  # timed NAME CMD... : JSON on stdout -> $OUT/NAME.json, wall time -> $OUT/NAME.wall_s
  local name=$1; shift
  local t0; t0=$(date +%s.%N)
  "$@" > "$OUT/$name.json"
  python3 -c "import sys; print(round(float(sys.argv[2]) - float(sys.argv[1]), 1))" "$t0" "$(date +%s.%N)" > "$OUT/$name.wall_s"
  echo "$name: $(cat "$OUT/$name.wall_s") s" >&2
}

for st in $STAGES; do case $st in
plant)   # as pipelines/paper.toml: ingest -> calibrate -> fit-residual (LSTM, both targets); no diagnose
  timed ingest phevcal ingest raw_data/*.parquet --name sample --rate-hz 10 --json
  timed calibrate phevcal calibrate --dataset sample --vehicle paper_phev --name sample-calibrated --dt-s 1.0 --json
  # --coolant-heat physics: the plant every table of control/README.md was measured on (built before
  # fit-residual's default became auto, 2026-12-18); COOLANT_HEAT=auto builds today's default plant
  timed fit-residual phevcal fit-residual --dataset sample --model lstm --target both --name $PLANT \
        --n-history 10 --seed 0 --dt-s 1.0 --coolant-heat ${COOLANT_HEAT:-physics} --json ;;
t5-train)
  timed train-rlecms$EP phevcal train-agent --plant $PLANT --strategy rl-ecms --cycle nedc --episodes $EP \
        --seeds 0,1,2 $TD $SEL --name hyb-rlecms$EP --json
  timed train-rl$EP phevcal train-agent --plant $PLANT --strategy rl --cycle nedc --episodes $EP \
        --seeds 0,1,2 $TD $SEL --name hyb-rl$EP --json ;;
t5-eval)
  AG=""; for s in 0 1 2; do AG="$AG --agent hyb-rlecms$EP-tau3-s$s --agent hyb-rl$EP-tau3-s$s"; done
  timed t5-eval$EP phevcal evaluate --plant $PLANT --cycle wltc --strategies dp,rl-ecms,rl,a-ecms,rb $AG --json
  timed t5-eval-dpstart phevcal evaluate --plant $PLANT --cycle wltc --strategies dp,ecms --dp-start-cost-g auto --json ;;
t6)
  AG=""; for s in 0 1 2; do AG="$AG --agent hyb-rlecms$EP-tau3-s$s --agent hyb-rl$EP-tau3-s$s"; done
  NS=${NOISE_SEED:-0}; NSUF=$([ "$NS" = 0 ] || echo "-noise$NS")
  timed t6-eval$EP$NSUF phevcal evaluate --plant $PLANT --cycle wltc --strategies rl-ecms,rl $AG \
        --disturbance 5,10,15,20 --noise-seed $NS --json ;;
tau)     # Table 4: one RL-ECMS agent per tau, seed 0, TAU_EP episodes
  TAU_EP=${TAU_EP:-128}
  timed train-tau phevcal train-agent --plant $PLANT --strategy rl-ecms --cycle nedc --episodes $TAU_EP \
        --tau 1.5:4.5:0.5 --seed 0 $TD $SEL --name hyb-tau$TAU_EP --json
  AG=""; for t in 1.5 2 2.5 3 3.5 4 4.5; do AG="$AG --agent hyb-tau$TAU_EP-tau$t-s0"; done
  timed tau-eval phevcal evaluate --plant $PLANT --cycle wltc --strategies rl-ecms $AG --json ;;
tau-seeds)  # Table 4 over seeds for the best two tau's of the sweep (tau 3's seeds 1, 2 are Table 5's agents)
  TAU_EP=${TAU_EP:-128}
  timed train-tau-seeds phevcal train-agent --plant $PLANT --strategy rl-ecms --cycle nedc --episodes $TAU_EP \
        --tau 2,2.5 --seeds 1,2 $TD $SEL --name hyb-tau$TAU_EP --json
  AG=""; for t in 2 2.5; do for s in 0 1 2; do AG="$AG --agent hyb-tau$TAU_EP-tau$t-s$s"; done; done
  timed tau-seeds-eval phevcal evaluate --plant $PLANT --cycle wltc --strategies rl-ecms $AG --json ;;
p7)      # issue point 7: batched setting vs the paper's (1 s decisions, 1 env, one update per step),
         # same P7_EP NEDC episodes, seed 0, same short warm-up (0.1 episode per env), 20-step targets both;
         # P7_CKPT: the paper run's checkpoint interval (4; 16 = the batched run's); P7_PARTS: which halves
  P7_EP=${P7_EP:-16}; SUF=$([ "$P7_EP" = 16 ] || echo "$P7_EP")   # the 16-episode run's names carry no suffix
  P7_SEED=${P7_SEED:-0}; [ "$P7_SEED" = 0 ] || SUF="$SUF-s$P7_SEED"  # nor seed 0's
  P7_PARTS=${P7_PARTS:-batched paper eval}
  case " $P7_PARTS " in *" batched "*)
  timed p7-batched$SUF phevcal train-agent --plant $PLANT --strategy rl-ecms --cycle nedc --episodes $P7_EP --seed $P7_SEED \
        $TD --warmup-episodes 0.1 --val-cycles udds,hwfet --checkpoint-every 16 --name hyb-p7-batched$SUF --json ;; esac
  case " $P7_PARTS " in *" paper "*)
  timed p7-paper$SUF phevcal train-agent --plant $PLANT --strategy rl-ecms --cycle nedc --episodes $P7_EP --seed $P7_SEED \
        --n-envs 1 --decision-s 1 --gradient-steps 1 --train-freq 1 --n-steps 20 --soc0-spread 0.05 \
        --warmup-episodes 0.1 --val-cycles udds,hwfet --checkpoint-every ${P7_CKPT:-4} --name hyb-p7-paper$SUF --json ;; esac
  case " $P7_PARTS " in *" eval "*)
  timed p7-eval$SUF phevcal evaluate --plant $PLANT --cycle wltc --strategies rl-ecms \
        --agent hyb-p7-batched$SUF --agent hyb-p7-paper$SUF --json ;; esac ;;
full)    # the paper's episode budget at the batched setting: FULL_EP (500) NEDC episodes per seed, its wall time;
         # FULL_SEEDS (default 0): seed 0's agent is hyb-rlecms-full<EP>, seed S's hyb-rlecms-full<EP>-sS
  FULL_EP=${FULL_EP:-500}; AG=""
  for s in ${FULL_SEEDS:-0}; do
    FS=$([ "$s" = 0 ] || echo "-s$s")
    timed train-full$FULL_EP$FS phevcal train-agent --plant $PLANT --strategy rl-ecms --cycle nedc --episodes $FULL_EP \
          --seed $s $TD $SEL --name hyb-rlecms-full$FULL_EP$FS --json
    AG="$AG --agent hyb-rlecms-full$FULL_EP$FS"
  done
  timed full$FULL_EP-eval phevcal evaluate --plant $PLANT --cycle wltc --strategies ${FULL_STRATS:-rl-ecms} $AG --json ;;
ckpt)    # diagnosis only (WLTC is looked at for every checkpoint, chosen by nothing): seed 0 of Table 5
         # with every evaluated policy kept, each driven on WLTC
  timed train-ckpt phevcal train-agent --plant $PLANT --strategy rl-ecms --cycle nedc --episodes $EP \
        --seed 0 $TD $SEL --keep-checkpoints --name hyb-rlecms$EP-ckpt --json
  timed ckpt-wltc python3 benchmarks/eval_rl_hybrid_checkpoints.py --plant $PLANT --agent hyb-rlecms$EP-ckpt ;;
fig16)   # Fig. 16: the other algorithms, one seed each, F16_EP episodes, same batched setting
  F16_EP=${F16_EP:-64}
  for algo in ${F16_ALGOS:-td3 ddpg dqn ppo}; do   # td3: equal to t5-train's seed 0 at EP=F16_EP (deterministic)
    timed train-$algo phevcal train-agent --plant $PLANT --strategy rl-ecms --algo $algo --cycle nedc \
          --episodes $F16_EP --seed 0 $TD $SEL --name hyb-$algo$F16_EP --json
  done
  AG=""; for algo in td3 ddpg dqn ppo; do AG="$AG --agent hyb-$algo$F16_EP"; done
  timed fig16-eval phevcal evaluate --plant $PLANT --cycle wltc --strategies rl-ecms $AG --json ;;
fig16-seeds)  # TD3 vs DDPG over seeds 0-2 at F16_EP; TD3's seeds 1, 2 are t5-train's at EP=F16_EP (hyb-rlecms<EP>)
  F16_EP=${F16_EP:-64}
  timed train-ddpg-seeds phevcal train-agent --plant $PLANT --strategy rl-ecms --algo ddpg --cycle nedc \
        --episodes $F16_EP --seeds 1,2 $TD $SEL --name hyb-ddpg$F16_EP --json
  timed fig16-seeds-eval phevcal evaluate --plant $PLANT --cycle wltc --strategies rl-ecms \
        --agent hyb-td3$F16_EP --agent hyb-rlecms$F16_EP-tau3-s1 --agent hyb-rlecms$F16_EP-tau3-s2 \
        --agent hyb-ddpg$F16_EP --agent hyb-ddpg$F16_EP-tau3-s1 --agent hyb-ddpg$F16_EP-tau3-s2 --json ;;
summary)
  python3 benchmarks/eval_rl_hybrid_summary.py "$OUT" ;;
*) echo "unknown stage $st" >&2; exit 2 ;;
esac; done
