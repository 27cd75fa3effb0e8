//! Training through the loop: a trivial task learned within 20k steps on three seeds,
//! resume after a crash reproducing the uninterrupted log, checkpoints the loop can run,
//! and a checkpoint of another architecture refused.

use std::sync::atomic::AtomicBool;
use vantage_lab::train::config::TrainConfig;
use vantage_lab::train::log::{mean_std, read_history};
use vantage_lab::train::Trainer;
use vantage_runtime::agents::learned::{Choice, LearnedPolicy};

fn trivial(seed: u64, steps: u64) -> TrainConfig {
    let mut c = TrainConfig {
        scenes: "procedural:0..4".into(),
        steps,
        envs: 4,
        // long episodes: random's return varies less, so 3σ is a sharper bar
        episode_steps: 128,
        width: 32,
        height: 32,
        seed,
        ..TrainConfig::default()
    };
    c.reward.mix = "progress".into();
    c.net.obs_width = 16;
    c.net.obs_height = 16;
    // CleanRL's 2.5e-4 is too slow for 20k steps: measured over seeds 0–2, 1e-3 cleared the
    // bar on two of three, 2e-3 on all three (margins 0.16, 0.10, 0.07 in return)
    c.ppo.learning_rate = 2e-3;
    c
}

/// A run folder's log, less its timings.
fn history(run: &std::path::Path) -> Vec<vantage_lab::train::log::UpdateLog> {
    let log = read_history(&run.join("log.jsonl")).unwrap();
    log.iter().map(|h| h.without_timing()).collect()
}

fn quiet() -> indicatif::ProgressBar {
    indicatif::ProgressBar::hidden()
}

#[test]
fn a_trivial_task_beats_random_by_three_sigma_on_three_seeds() {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let stop = AtomicBool::new(false);
    for seed in 0..3 {
        let dir = tempfile::tempdir().unwrap();
        let mut t = Trainer::open(trivial(seed, 19_968), dir.path(), None, false).unwrap();
        let summary = t.run(&stop, &quiet()).unwrap();
        assert_eq!(summary.steps, 19_968);
        // held-out start poses (an update index training never reached), 3 episodes per env
        let tag = 1_000_000 + seed;
        // the stochastic policy PPO optimises (greedy decoding of a 20k-step policy can
        // lock into a turn-in-place loop)
        let random = t.evaluate_random(tag, 3).unwrap();
        let learned = t.evaluate(tag, 3, Choice::Sample).unwrap();
        let (rm, rs) = mean_std(&random);
        let (lm, ls) = mean_std(&learned);
        println!(
            "seed {seed}: learned {lm:.3} ± {ls:.3}, random {rm:.3} ± {rs:.3} over {} episodes ({:.0} s)",
            learned.len(),
            summary.seconds
        );
        assert!(
            lm > rm + 3.0 * rs,
            "seed {seed}: learned {lm} does not beat random {rm} + 3·{rs}"
        );
    }
}

#[test]
fn a_resumed_run_writes_the_same_log_as_an_uninterrupted_one() {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let stop = AtomicBool::new(false);
    let mut c = trivial(11, 6 * 128);
    c.envs = 2;
    c.episode_steps = 32;
    c.episodes_per_update = 2;
    c.checkpoint_every = 2;
    let whole = tempfile::tempdir().unwrap();
    let mut t = Trainer::open(c.clone(), whole.path(), None, false).unwrap();
    t.run(&stop, &quiet()).unwrap();
    let expected = history(whole.path());
    assert_eq!(expected.len(), 6);
    drop(t);

    let split = tempfile::tempdir().unwrap();
    let mut t = Trainer::open(c.clone(), split.path(), None, false).unwrap();
    // three updates, then a "crash": the last checkpoint was after update 2
    t.run_updates(&stop, &quiet(), Some(3)).unwrap();
    drop(t);
    assert_eq!(
        read_history(&split.path().join("log.jsonl")).unwrap().len(),
        3
    );
    let e = Trainer::open(c.clone(), split.path(), None, false)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("--resume"), "{e}");
    let mut t = Trainer::open(c.clone(), split.path(), None, true).unwrap();
    assert_eq!(t.state.update, 2, "resumed from the last checkpoint");
    t.run(&stop, &quiet()).unwrap();
    let got = history(split.path());
    assert_eq!(got, expected);
    let a = std::fs::read(whole.path().join("policy.safetensors")).unwrap();
    let b = std::fs::read(split.path().join("policy.safetensors")).unwrap();
    assert!(a == b, "the final weights are identical");
    assert!(split.path().join("curves.png").exists());
    let csv = std::fs::read_to_string(split.path().join("log.csv")).unwrap();
    assert_eq!(csv.lines().count(), 7, "header and six updates");
}

#[test]
fn checkpoints_load_into_the_loop_and_mismatches_are_refused() {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let stop = AtomicBool::new(false);
    let mut c = trivial(3, 64);
    c.envs = 1;
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::open(c.clone(), dir.path(), None, false).unwrap();
    t.run(&stop, &quiet()).unwrap();
    let p = LearnedPolicy::from_checkpoint(dir.path(), Choice::Greedy, 0).unwrap();
    assert_eq!(p.arch(), &t.net.arch);

    // fine-tuning from it with another observation size is an error naming both
    let mut other = c.clone();
    other.net.obs_width = 32;
    let out = tempfile::tempdir().unwrap();
    let e = Trainer::open(other, out.path(), Some(dir.path()), false)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("width: 16") && e.contains("width: 32"), "{e}");
    // the same architecture is accepted and starts from those weights
    let t2 = Trainer::open(c, out.path(), Some(dir.path()), false).unwrap();
    assert_eq!(t2.net.values().unwrap(), t.net.values().unwrap());
}

/// `goal_sector` with a decision every 4 frames: steps count frames, each decision is
/// credited with the rewards of the frames it steered (a debug assertion in the worker
/// fails when a frame's reward is dropped), and the checkpoint keeps the cadence and the
/// map channels.
#[test]
fn a_goal_sector_run_decides_every_k_frames_and_keeps_every_reward() {
    std::env::set_var("XDG_RUNTIME_DIR", std::env::temp_dir());
    let stop = AtomicBool::new(false);
    let mut c = trivial(5, 2 * 2 * 64);
    c.envs = 2;
    c.episode_steps = 64;
    c.reward.mix = "surface".into();
    c.net.actions = vantage_policy::ActionSet::GoalSector;
    c.net.decide_every = 4;
    c.net.seen = true;
    c.net.map = true;
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::open(c.clone(), dir.path(), None, false).unwrap();
    let summary = t.run(&stop, &quiet()).unwrap();
    assert_eq!(
        (summary.updates, summary.steps),
        (2, 256),
        "steps are frames"
    );
    let history = read_history(&dir.path().join("log.jsonl")).unwrap();
    // a surface reward is the share of new surface in each frame: an episode that walks
    // and turns for 64 frames sees some
    assert!(
        history.iter().all(|h| h.mean_return > 0.05),
        "{:?}",
        history[0].mean_return
    );
    let p = LearnedPolicy::from_checkpoint(dir.path(), Choice::Greedy, 0).unwrap();
    assert_eq!(p.arch().decide_every, 4);
    assert!(p.arch().obs.map);
    assert_eq!(p.arch(), &t.net.arch);
    // a cadence the action set cannot keep is refused by name
    let mut bad = c.clone();
    bad.net.actions = vantage_policy::ActionSet::Motions;
    bad.net.map = false;
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("decide_every"), "{e}");
}
