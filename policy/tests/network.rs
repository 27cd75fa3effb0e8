//! The allocation-free forward against candle's, checkpoints, and PPO/GAE against
//! hand-computed values.

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use vantage_policy::adam::Adam;
use vantage_policy::ppo::{self, gae, losses, Batch, PpoConfig, Steps, Targets};
use vantage_policy::{checkpoint, ActorCritic, Arch, Inference, ObsSpec, ACTIONS, FEATURES};

fn small_arch(width: u32, height: u32, depth: bool) -> Arch {
    Arch {
        obs: ObsSpec {
            width,
            height,
            depth,
            seen: false,
            map: false,
            episode_steps: 16,
        },
        conv_channels: vec![8, 8],
        hidden: 32,
        ..Arch::default()
    }
}

/// Random non-trivial weights (biases too), so the comparison sees every term.
fn perturbed(arch: &Arch, seed: u64) -> Vec<Vec<f32>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = vantage_policy::init::initial_values(arch, seed);
    for p in &mut v {
        for x in p.iter_mut() {
            *x += rng.random_range(-0.2..0.2);
        }
    }
    v
}

#[test]
fn no_allocation_forward_matches_candle() {
    let mut worst = 0f32;
    for (k, arch) in [
        Arch::default(),
        small_arch(17, 9, false),
        small_arch(32, 32, true),
        // channel counts that are not multiples of the forward's blocks of four
        Arch {
            conv_channels: vec![6, 5],
            ..small_arch(13, 11, true)
        },
    ]
    .into_iter()
    .enumerate()
    {
        let values = perturbed(&arch, k as u64);
        let net = ActorCritic::from_values(arch.clone(), &values).unwrap();
        let mut inf = Inference::new(arch.clone(), values).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(99);
        let batch = 3;
        let obs: Vec<f32> = (0..batch * arch.obs.len()).map(|_| rng.random()).collect();
        let feats: Vec<f32> = (0..batch * FEATURES).map(|_| rng.random()).collect();
        let (o, f) = net.inputs(&obs, &feats, batch).unwrap();
        let out = net.forward(&o, &f).unwrap();
        let logits = out.logits.to_vec2::<f32>().unwrap();
        let values = out.values.to_vec1::<f32>().unwrap();
        for b in 0..batch {
            inf.input_mut()
                .copy_from_slice(&obs[b * arch.obs.len()..(b + 1) * arch.obs.len()]);
            let mut fe = [0f32; FEATURES];
            fe.copy_from_slice(&feats[b * FEATURES..(b + 1) * FEATURES]);
            let d = inf.forward(&fe);
            for (mine, theirs) in d.logits.iter().zip(&logits[b]) {
                let rel = (mine - theirs).abs() / theirs.abs().max(1e-2);
                worst = worst.max(rel);
            }
            let rel = (d.value - values[b]).abs() / values[b].abs().max(1e-2);
            worst = worst.max(rel);
        }
    }
    println!("worst relative difference, logits and values: {worst:.2e}");
    assert!(worst < 1e-4, "plain forward differs from candle by {worst}");
}

#[test]
fn gae_matches_hand_computed_values() {
    // γ = λ = 0.5; the episode ends after step 1, so step 0 does not see step 2
    let (adv, ret) = gae(
        &[1.0, 0.0, 2.0],
        &[0.5, 1.0, 0.0],
        &[false, true, false],
        3.0,
        0.5,
        0.5,
    );
    // t2: δ = 2 + 0.5·3 − 0 = 3.5; t1: δ = 0 − 1 = −1 (ended); t0: δ = 1 + 0.5·1 − 0.5 = 1,
    // A0 = 1 + 0.25·(−1) = 0.75
    for (got, want) in adv.iter().zip([0.75, -1.0, 3.5]) {
        assert!((got - want).abs() < 1e-6, "{adv:?}");
    }
    for (got, want) in ret.iter().zip([1.25, 0.0, 3.5]) {
        assert!((got - want).abs() < 1e-6, "{ret:?}");
    }
}

#[test]
fn ppo_losses_match_hand_computed_values() {
    let dev = Device::Cpu;
    let cfg = PpoConfig::default();
    let logits = Tensor::zeros((2, ACTIONS), candle_core::DType::F32, &dev).unwrap();
    let values = Tensor::from_slice(&[0.5f32, 0.0], 2, &dev).unwrap();
    let third = (1.0f32 / 3.0).ln();
    let targets = Targets::new(
        &[0, 1],
        &[third, 0.5f32.ln()],
        &[0.0, 0.0],
        &[1.0, -1.0],
        &[1.0, 1.0],
        false,
    )
    .unwrap();
    let l = losses(&cfg, &logits, &values, &targets).unwrap();
    // ratios 1 and 2/3 (clipped to 0.8): pg = mean(−1, max(2/3, 0.8)) = −0.1
    // values: clipped prediction 0.2 for sample 0 → 0.5 · mean(max(0.25, 0.64), 1) = 0.41
    // entropy of uniform over 3 = ln 3; approx KL = mean(0, (2/3 − 1) − ln(2/3))
    let ln3 = 3f32.ln();
    let kl = 0.5 * ((2.0 / 3.0 - 1.0) - (2.0f32 / 3.0).ln());
    let total = -0.1 - 0.01 * ln3 + 0.5 * 0.41;
    let checks = [
        ("policy", l.policy, -0.1),
        ("value", l.value, 0.41),
        ("entropy", l.entropy, ln3),
        ("approx_kl", l.approx_kl, kl),
        ("clip_fraction", l.clip_fraction, 0.5),
        ("total", l.total.to_scalar::<f32>().unwrap(), total),
    ];
    for (name, got, want) in checks {
        assert!((got - want).abs() < 1e-5, "{name}: {got} vs {want}");
    }
}

#[test]
fn updates_raise_the_probability_of_advantaged_actions() {
    let arch = small_arch(8, 8, false);
    let net = ActorCritic::new(arch.clone(), 1).unwrap();
    let mut adam = Adam::new(&net.vars, 1e-5).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 64;
    let obs: Vec<f32> = (0..n * arch.obs.len()).map(|_| rng.random()).collect();
    let features = vec![0f32; n * FEATURES];
    let (o, f) = net.inputs(&obs, &features, n).unwrap();
    let before = vantage_policy::net::log_probs(&net.forward(&o, &f).unwrap().logits)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    // action 2 always has advantage +1, the others −1
    let actions: Vec<u32> = (0..n).map(|i| (i % 3) as u32).collect();
    let batch = Batch {
        steps: Steps {
            log_probs: (0..n).map(|i| before[i][actions[i] as usize]).collect(),
            values: vec![0.0; n],
            obs: obs.clone(),
            features: features.clone(),
            actions: actions.clone(),
        },
        advantages: actions
            .iter()
            .map(|&a| if a == 2 { 1.0 } else { -1.0 })
            .collect(),
        returns: vec![0.0; n],
    };
    let cfg = PpoConfig::default();
    for _ in 0..5 {
        ppo::update(&net, &mut adam, &cfg, &batch, 1e-3, &mut rng).unwrap();
    }
    let after = vantage_policy::net::log_probs(&net.forward(&o, &f).unwrap().logits)
        .unwrap()
        .to_vec2::<f32>()
        .unwrap();
    let mean = |lp: &Vec<Vec<f32>>| lp.iter().map(|r| r[2].exp()).sum::<f32>() / n as f32;
    assert!(
        mean(&after) > mean(&before) + 0.05,
        "P(action 2) {} → {}",
        mean(&before),
        mean(&after)
    );
}

#[test]
fn checkpoint_round_trip_and_mismatches() {
    let dir = tempfile::tempdir().unwrap();
    let arch = small_arch(16, 16, true);
    let values = perturbed(&arch, 7);
    let path = dir.path().join("policy");
    checkpoint::save(
        &path,
        &arch,
        &values,
        serde_json::json!({"reward": "novelty"}),
    )
    .unwrap();
    // through the folder, the .json or the stem
    for p in [
        dir.path().to_owned(),
        dir.path().join("policy.json"),
        path.clone(),
    ] {
        let (ck, loaded) = checkpoint::load(&p).unwrap();
        assert_eq!(ck.arch, arch);
        assert_eq!(loaded, values);
        assert_eq!(ck.meta["reward"], "novelty");
    }
    // no temp files left behind
    let names: Vec<String> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(names.len(), 2, "{names:?}");

    // a run configured for another observation size: the error names both
    let (ck, _) = checkpoint::load(&path).unwrap();
    let mut other = arch.clone();
    other.obs.width = 64;
    let e = ck.expect_arch(&path, &other).unwrap_err().to_string();
    assert!(e.contains("width: 16") && e.contains("width: 64"), "{e}");

    // weights of another architecture under this JSON: checksum, then shapes
    let bigger = small_arch(16, 16, false);
    let other_dir = dir.path().join("other");
    checkpoint::save(
        &other_dir.join("policy"),
        &bigger,
        &perturbed(&bigger, 1),
        serde_json::Value::Null,
    )
    .unwrap();
    std::fs::copy(
        other_dir.join("policy.safetensors"),
        dir.path().join("policy.safetensors"),
    )
    .unwrap();
    let e = checkpoint::load(&path).unwrap_err().to_string();
    assert!(e.contains("different saves"), "{e}");
    let mut json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("policy.json")).unwrap())
            .unwrap();
    let bytes = std::fs::read(dir.path().join("policy.safetensors")).unwrap();
    json["weights_fnv1a64"] = format!("{:016x}", checkpoint::fnv1a64(&bytes)).into();
    std::fs::write(dir.path().join("policy.json"), json.to_string()).unwrap();
    let e = checkpoint::load(&path).unwrap_err().to_string();
    assert!(
        e.contains("conv0.weight") && e.contains("[8, 3, 3, 3]"),
        "{e}"
    );

    // a missing file names its path
    let e = checkpoint::load(&dir.path().join("nothing"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("nothing.json"), "{e}");
}

#[test]
fn the_candle_free_loader_reads_what_candle_wrote() {
    // the committed policy's weights were written by candle at training time
    let path =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../policies/sift_keyframe_novelty");
    let (ck, values) = checkpoint::load(&path).unwrap();
    let (weights, _) = checkpoint::paths(&path);
    let by_candle = candle_core::safetensors::load(&weights, &Device::Cpu).unwrap();
    assert_eq!(by_candle.len(), values.len());
    for (p, v) in ck.arch.params().iter().zip(&values) {
        let t = by_candle[&p.name]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(&t, v, "{}", p.name);
    }
    // a cut-off weights file is refused with its path, not a panic
    let dir = tempfile::tempdir().unwrap();
    let stem = dir.path().join("cut");
    checkpoint::save(&stem, &ck.arch, &values, serde_json::Value::Null).unwrap();
    let (w, json) = checkpoint::paths(&stem);
    let bytes = std::fs::read(&w).unwrap();
    std::fs::write(&w, &bytes[..bytes.len() / 2]).unwrap();
    // keep the checksum consistent so the parser, not the checksum, sees the cut
    let mut desc: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    desc["weights_fnv1a64"] =
        format!("{:016x}", checkpoint::fnv1a64(&bytes[..bytes.len() / 2])).into();
    std::fs::write(&json, desc.to_string()).unwrap();
    let err = checkpoint::load(&stem).unwrap_err().to_string();
    assert!(
        err.contains("not a safetensors file") && err.contains("cut.safetensors"),
        "{err}"
    );
}
