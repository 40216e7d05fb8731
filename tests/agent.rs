//! Agent tests: gradient routing, the TD target by hand, learning, checkpoints, determinism.

use ddpg_pixels::agent::noise::AgentRng;
use ddpg_pixels::agent::{
    Agent, AgentConfig, AgentError, Exploration, Obs, ObsRef, ObsSpec, Precision, Preset,
    UpdateParts, policy_file,
};
use ddpg_pixels::replay::Batch;
use tch::{Device, Kind, Tensor};

fn threads() {
    tch::set_num_threads(1);
}

fn px(c: usize, h: usize, w: usize) -> ObsSpec {
    ObsSpec::Pixels {
        channels: c,
        height: h,
        width: w,
    }
}

/// A random batch for `obs` (pixels or state).
fn random_batch(rng: &mut AgentRng, obs: ObsSpec, a: usize, n: usize) -> Batch {
    let m = n * obs.numel();
    let draw = |rng: &mut AgentRng| {
        if obs.is_pixels() {
            Obs::Pixels((0..m).map(|_| rng.below(256) as u8).collect())
        } else {
            Obs::State((0..m).map(|_| rng.normal() as f32).collect())
        }
    };
    Batch {
        size: n,
        obs: draw(rng),
        next_obs: draw(rng),
        action: (0..n * a)
            .map(|_| rng.uniform_range(-1.0, 1.0) as f32)
            .collect(),
        reward: (0..n).map(|_| rng.uniform() as f32).collect(),
        discount: (0..n).map(|_| 0.97f32).collect(),
        ids: (0..n as u64).collect(),
    }
}

/// A small pixel agent in fp32 on every CPU (`auto` would be bf16 where the CPU has bf16
/// units); the bf16 tests ask for bf16 themselves.
fn small_pixel_cfg() -> AgentConfig {
    let mut c = AgentConfig::preset(Preset::Default, true);
    c.hidden = vec![32, 32];
    c.trunk_dim = 16;
    c.conv_filters = 8;
    c.precision = Precision::Fp32;
    c
}

/// Copies of every flat buffer: group -> (online, target, m, v).
fn snapshot(agent: &Agent) -> Vec<(String, [Tensor; 4])> {
    agent
        .groups()
        .iter()
        .map(|(n, g)| {
            (
                n.to_string(),
                [
                    g.online.data.copy(),
                    g.target.data.copy(),
                    g.adam.m.copy(),
                    g.adam.v.copy(),
                ],
            )
        })
        .collect()
}

fn same(a: &Tensor, b: &Tensor) -> bool {
    a.size() == b.size() && a.equal(b)
}

fn group<'a>(s: &'a [(String, [Tensor; 4])], name: &str) -> &'a [Tensor; 4] {
    &s.iter().find(|(n, _)| n == name).unwrap().1
}

fn parts(critic: bool, actor: bool, targets: bool) -> UpdateParts {
    UpdateParts {
        critic,
        actor,
        targets,
    }
}

/// Runs the three parts separately and checks which buffers each moves.
fn check_routing(cfg: &AgentConfig, obs: ObsSpec) {
    let mut agent = Agent::new(cfg, obs, 2, Device::Cpu, 1).unwrap();
    let mut rng = AgentRng::new(2);
    let batch = random_batch(&mut rng, obs, 2, 8);
    // Make online and target differ first (a few full updates), so that soft updates show.
    for _ in 0..3 {
        agent.update(&batch, 0).unwrap();
    }
    let names: Vec<String> = agent.groups().iter().map(|(n, _)| n.to_string()).collect();
    let critic_side = ["encoder", "critic"];

    // Actor loss: moves the actor (and its own encoder) only.
    let s0 = snapshot(&agent);
    agent
        .update_parts(&batch, 0, parts(false, true, false), true)
        .unwrap();
    let s1 = snapshot(&agent);
    for n in &names {
        let (a, b) = (group(&s0, n), group(&s1, n));
        let actor_side = n == "actor" || n == "actor_encoder";
        let has_params = a[0].numel() > 0;
        assert_eq!(
            !same(&a[0], &b[0]),
            actor_side && has_params,
            "actor loss vs {n} params"
        );
        assert!(same(&a[1], &b[1]), "actor loss moved target {n}");
    }

    // Critic loss: moves the critic and the (critic's) encoder only.
    agent
        .update_parts(&batch, 0, parts(true, false, false), true)
        .unwrap();
    let s2 = snapshot(&agent);
    for n in &names {
        let (a, b) = (group(&s1, n), group(&s2, n));
        let has_params = a[0].numel() > 0;
        let moved = !same(&a[0], &b[0]);
        assert_eq!(
            moved,
            critic_side.contains(&n.as_str()) && has_params,
            "critic loss vs {n}"
        );
        assert!(same(&a[1], &b[1]), "critic loss moved target {n}");
    }

    // Soft update: targets move by exactly their rate (tau, or encoder_tau for the encoders)
    // times (online - target); online untouched.
    agent
        .update_parts(&batch, 0, parts(false, false, true), true)
        .unwrap();
    let s3 = snapshot(&agent);
    for n in &names {
        let (a, b) = (group(&s2, n), group(&s3, n));
        assert!(same(&a[0], &b[0]), "soft update moved online {n}");
        let encoder = n == "encoder" || n == "actor_encoder";
        let rate = if encoder && cfg.encoder_tau > 0.0 {
            cfg.encoder_tau
        } else {
            cfg.tau
        };
        assert_eq!(cfg.target_rate(n), rate, "{n}: target_rate");
        if a[0].numel() > 0 {
            let expected = &a[1] + (&a[0] - &a[1]) * rate;
            // Within one rounding of the largest value (LayerNorm weights sit near 1).
            let err = (&b[1] - &expected).abs().max().double_value(&[]);
            let scale = a[1].abs().max().double_value(&[]).max(1.0);
            assert!(
                err <= f32::EPSILON as f64 * scale,
                "{n}: target off by {err}"
            );
        }
        assert!(same(&b[1], &a[1].lerp(&a[0], rate)), "{n}: not the lerp");
        if a[0].numel() > 0 {
            assert!(!same(&a[1], &b[1]), "{n}: target did not move");
        }
    }
}

#[test]
fn gradient_routing_pixels_shared_encoder() {
    threads();
    let mut c = small_pixel_cfg();
    check_routing(&c, px(9, 20, 20));
    c.critic_layer_norm = false;
    check_routing(&c, px(9, 20, 20));
}

#[test]
fn gradient_routing_pixels_actor_trunk() {
    threads();
    let mut c = small_pixel_cfg();
    c.actor_trunk = true;
    let obs = px(9, 20, 20);
    check_routing(&c, obs);
    // The actor owns a trunk over the conv features (8 filters x 5 x 5 after the stack).
    let agent = Agent::new(&c, obs, 1, Device::Cpu, 0).unwrap();
    let layout = layout_of(&agent, "actor");
    let trunk = layout.iter().find(|(n, _)| n == "trunk.linear.weight");
    assert_eq!(trunk.map(|(_, s)| s.clone()), Some(vec![16, 8 * 5 * 5]));
    // The actor loss trains that trunk.
    let trunk_w = |ag: &Agent| {
        let g = ag
            .groups()
            .into_iter()
            .find(|(n, _)| *n == "actor")
            .unwrap()
            .1;
        let t = g.online.named_tensors("");
        t.into_iter()
            .find(|(n, _)| n == "trunk.linear.weight")
            .unwrap()
            .1
            .copy()
    };
    let mut agent = agent;
    let mut rng = AgentRng::new(3);
    let batch = random_batch(&mut rng, obs, 1, 8);
    let before = trunk_w(&agent);
    agent
        .update_parts(&batch, 0, parts(false, true, false), true)
        .unwrap();
    assert!(!same(&before, &trunk_w(&agent)), "actor trunk did not move");
    // It does not combine with separate encoders.
    c.separate_encoders = true;
    assert!(Agent::new(&c, obs, 1, Device::Cpu, 0).is_err());
}

#[test]
fn gradient_routing_pixels_critic_layer_norm() {
    threads();
    // The default preset has it for pixels and for state; the paper preset has it for neither.
    assert!(AgentConfig::preset(Preset::Default, true).critic_layer_norm);
    assert!(AgentConfig::preset(Preset::Default, false).critic_layer_norm);
    assert!(!AgentConfig::preset(Preset::Paper, true).critic_layer_norm);
    assert!(!AgentConfig::preset(Preset::Paper, false).critic_layer_norm);
    let mut c = small_pixel_cfg();
    check_routing(&c, px(9, 20, 20));
    // One LayerNorm per hidden layer of each critic head, none elsewhere.
    let agent = Agent::new(&c, px(9, 20, 20), 1, Device::Cpu, 0).unwrap();
    let mut lns = Vec::new();
    for (g, set) in agent.groups() {
        for (n, shape) in set.online.layout() {
            if n.contains(".ln.weight") && !n.starts_with("trunk.") {
                lns.push(format!("{g}/{n} {shape:?}"));
            }
        }
    }
    assert_eq!(
        lns,
        [
            "critic/q1.fc0.ln.weight [32]",
            "critic/q1.fc1.ln.weight [32]",
            "critic/q2.fc0.ln.weight [32]",
            "critic/q2.fc1.ln.weight [32]"
        ]
    );
    // It does not combine with batch norm.
    c.batch_norm = true;
    let e = Agent::new(&c, px(9, 20, 20), 1, Device::Cpu, 0)
        .err()
        .unwrap();
    assert!(
        e.to_string().contains("set agent.critic_layer_norm=false"),
        "{e}"
    );
}

#[test]
fn gradient_routing_pixels_separate_encoders_batch_norm() {
    threads();
    let mut c = small_pixel_cfg();
    c.separate_encoders = true;
    c.batch_norm = true;
    c.critic_layer_norm = false;
    c.twin_critics = false;
    check_routing(&c, px(9, 20, 20));
}

#[test]
fn encoder_tau_sets_the_target_encoders_rate_only() {
    threads();
    let mut c = small_pixel_cfg();
    c.encoder_tau = 0.05;
    check_routing(&c, px(9, 20, 20));
    let mut c = small_pixel_cfg();
    c.separate_encoders = true;
    c.encoder_tau = 0.2;
    check_routing(&c, px(9, 20, 20));

    // At 1 the target encoder is the online one after each update; the critic's target is not.
    let mut c = small_pixel_cfg();
    c.encoder_tau = 1.0;
    let obs = px(9, 20, 20);
    let mut agent = Agent::new(&c, obs, 2, Device::Cpu, 1).unwrap();
    let mut rng = AgentRng::new(5);
    let batch = random_batch(&mut rng, obs, 2, 8);
    for _ in 0..3 {
        agent.update(&batch, 0).unwrap();
    }
    let s = snapshot(&agent);
    let enc = group(&s, "encoder");
    assert!(
        same(&enc[0], &enc[1]),
        "target encoder is not the online one"
    );
    let critic = group(&s, "critic");
    assert!(
        !same(&critic[0], &critic[1]),
        "critic target followed at rate 1"
    );

    // Out of range is a config error; 0 (the default) is tau.
    for bad in [-0.1, 1.5, f64::NAN] {
        c.encoder_tau = bad;
        assert!(
            Agent::new(&c, obs, 2, Device::Cpu, 1).is_err(),
            "{bad} accepted"
        );
    }
    let d = AgentConfig::preset(Preset::Default, true);
    assert_eq!(d.encoder_tau, 0.0);
    assert_eq!(d.target_rate("encoder"), d.tau);
}

/// TD3's delayed actor (`policy_delay = 2`): the critic moves on every update; the actor and
/// every target move only on every second update, which alone reports an actor loss. Checked
/// from state and from pixels (where the encoder's target follows the same turns).
#[test]
fn policy_delay_moves_the_actor_and_targets_every_second_update() {
    threads();
    for (mut c, obs) in [
        (
            AgentConfig::preset(Preset::Default, false),
            ObsSpec::State { dim: 5 },
        ),
        (small_pixel_cfg(), px(9, 20, 20)),
    ] {
        c.policy_delay = 2;
        let mut agent = Agent::new(&c, obs, 2, Device::Cpu, 1).unwrap();
        let mut rng = AgentRng::new(3);
        let batch = random_batch(&mut rng, obs, 2, 8);
        for update in 1..=4 {
            let before = snapshot(&agent);
            let stats = agent.update(&batch, 0).unwrap();
            let after = snapshot(&agent);
            let actor_turn = update % 2 == 0;
            assert!(
                stats.critic_loss.is_some(),
                "update {update}: no critic loss"
            );
            assert_eq!(
                stats.actor_loss.is_some(),
                actor_turn,
                "update {update}: actor loss {:?}",
                stats.actor_loss
            );
            for (name, _) in agent.groups() {
                let (a, b) = (group(&before, name), group(&after, name));
                if a[0].numel() == 0 {
                    continue;
                }
                let online_moved = !same(&a[0], &b[0]);
                let target_moved = !same(&a[1], &b[1]);
                let expect_online = name != "actor" || actor_turn;
                assert_eq!(
                    online_moved, expect_online,
                    "update {update}: {name} online"
                );
                assert_eq!(target_moved, actor_turn, "update {update}: {name} target");
            }
        }
    }
    let mut c = AgentConfig::preset(Preset::Default, false);
    c.policy_delay = 0;
    assert!(Agent::new(&c, ObsSpec::State { dim: 5 }, 2, Device::Cpu, 1).is_err());
}

#[test]
fn gradient_routing_state() {
    threads();
    let mut c = AgentConfig::preset(Preset::Paper, false);
    c.hidden = vec![16, 16];
    check_routing(&c, ObsSpec::State { dim: 5 });
    let c = AgentConfig::preset(Preset::Default, false);
    check_routing(&c, ObsSpec::State { dim: 5 });
}

/// The state default with a state trunk of width `t`.
fn state_trunk_cfg(t: usize) -> AgentConfig {
    let mut c = AgentConfig::preset(Preset::Default, false);
    c.state_trunk = true;
    c.trunk_dim = t;
    c
}

/// The state trunk is the encoder: trained by the critic loss only, soft-updated at the
/// encoder's rate, and what the heads read.
#[test]
fn gradient_routing_state_trunk() {
    threads();
    let mut c = state_trunk_cfg(6);
    c.hidden = vec![16, 16];
    let obs = ObsSpec::State { dim: 5 };
    let a = Agent::new(&c, obs, 2, Device::Cpu, 1).unwrap();
    assert_eq!(
        layout_of(&a, "encoder"),
        [
            ("trunk.linear.weight".to_string(), vec![6, 5]),
            ("trunk.linear.bias".to_string(), vec![6]),
            ("trunk.ln.weight".to_string(), vec![6]),
            ("trunk.ln.bias".to_string(), vec![6]),
        ]
    );
    assert_eq!(
        layout_of(&a, "actor")[0],
        ("fc0.weight".to_string(), vec![16, 6])
    );
    check_routing(&c, obs);
    c.encoder_tau = 0.05;
    check_routing(&c, obs);
    // The paper's separate encoders: the actor's own trunk, trained by the actor loss.
    c.separate_encoders = true;
    check_routing(&c, obs);
    // A trunk needs a width.
    c.trunk_dim = 0;
    let e = Agent::new(&c, obs, 2, Device::Cpu, 1).err().unwrap();
    assert!(e.to_string().contains("trunk_dim"), "{e}");
}

/// The state trunk's features by hand from its online weights: tanh(LN(W s + b)).
#[test]
fn state_trunk_features_by_hand() {
    threads();
    let c = state_trunk_cfg(7);
    let obs = ObsSpec::State { dim: 4 };
    let mut a = Agent::new(&c, obs, 2, Device::Cpu, 3).unwrap();
    let mut rng = AgentRng::new(4);
    for _ in 0..3 {
        a.update(&random_batch(&mut rng, obs, 2, 8), 0).unwrap();
    }
    let s = [0.5f32, -1.5, 2.0, 0.25, -0.1, 0.3, 0.0, 4.0];
    let got = a.features(ObsRef::State(&s)).unwrap();
    let e = params_of(&a, "encoder", false);
    let x = Tensor::from_slice(&s).view([2, 4]);
    assert_eq!(got.len(), 14);
    assert_close(&got, &trunk_by_hand(&e, &x), 1e-6);
    // The critic's first layer reads the 7 features, not the 4 state numbers.
    assert_eq!(layout_of(&a, "critic")[0].1, vec![c.hidden[0] as i64, 7]);
}

/// ELU layers before the state trunk (`state_encoder_hidden`): encoder parameters (trained by
/// the critic loss only, soft-updated with the trunk), the features tanh(LN(W2 elu(W1 s + b1)
/// + b2)) by hand, and a policy file that describes them in order.
#[test]
fn state_encoder_hidden_layers_feed_the_trunk() {
    threads();
    let mut c = state_trunk_cfg(6);
    c.hidden = vec![16, 16];
    c.state_encoder_hidden = vec![8, 7];
    let obs = ObsSpec::State { dim: 5 };
    let mut a = Agent::new(&c, obs, 2, Device::Cpu, 3).unwrap();
    let shapes: Vec<(String, Vec<i64>)> = [
        ("hidden0.weight", vec![8, 5]),
        ("hidden0.bias", vec![8]),
        ("hidden1.weight", vec![7, 8]),
        ("hidden1.bias", vec![7]),
        ("trunk.linear.weight", vec![6, 7]),
        ("trunk.linear.bias", vec![6]),
        ("trunk.ln.weight", vec![6]),
        ("trunk.ln.bias", vec![6]),
    ]
    .into_iter()
    .map(|(n, s)| (n.to_string(), s))
    .collect();
    assert_eq!(layout_of(&a, "encoder"), shapes);
    assert_eq!(layout_of(&a, "critic")[0].1, vec![16, 6]);
    check_routing(&c, obs);
    let s = TWO_STATES;
    let got = features_after_updates(&mut a, obs);
    let e = params_of(&a, "encoder", false);
    let elu = |x: Tensor| x.clamp_min(0.0) + (x.clamp_max(0.0).exp() - 1.0);
    let x = Tensor::from_slice(&s).view([2, 5]);
    let h1 = dense(&x, &e("hidden0.weight"), &e("hidden0.bias"));
    // Both branches of the ELU are exercised.
    assert!(h1.min().double_value(&[]) < 0.0 && h1.max().double_value(&[]) > 0.0);
    let h2 = elu(dense(&elu(h1), &e("hidden1.weight"), &e("hidden1.bias")));
    assert_eq!(got.len(), 12);
    assert_close(&got, &trunk_by_hand(&e, &h2), 1e-5);
    // The policy file lists them between the state and the trunk, with their widths.
    let d = policy_file::describe(&a, None);
    let enc = &d["architecture"]["encoder"];
    let hid = enc["hidden"].as_array().unwrap();
    let dims: Vec<_> = hid
        .iter()
        .map(|l| (l["in"].as_i64().unwrap(), l["out"].as_i64().unwrap()))
        .collect();
    assert_eq!(dims, [(5, 8), (8, 7)]);
    assert!(hid.iter().all(|l| l["activation"] == "elu"));
    assert_eq!(hid[1]["weight"], "encoder.hidden1.weight");
    assert_eq!(enc["trunk"]["linear"]["in"], 7);
    // Without them the list is empty and the trunk reads the state.
    let plain = Agent::new(&state_trunk_cfg(6), obs, 2, Device::Cpu, 3).unwrap();
    let d = policy_file::describe(&plain, None);
    assert_eq!(
        d["architecture"]["encoder"]["hidden"],
        serde_json::json!([])
    );
    assert_eq!(d["architecture"]["encoder"]["trunk"]["linear"]["in"], 5);
    // They feed the trunk, so they need it; and a width of 0 is an error.
    c.state_trunk = false;
    let e = Agent::new(&c, obs, 2, Device::Cpu, 1).err().unwrap();
    assert!(e.to_string().contains("state_encoder_hidden"), "{e}");
    c.state_trunk = true;
    c.state_encoder_hidden = vec![8, 0];
    let e = Agent::new(&c, obs, 2, Device::Cpu, 1).err().unwrap();
    assert!(e.to_string().contains("positive"), "{e}");
}

/// With `state_trunk_concat` the features are the trunk's output, then the state: the heads
/// and the actor read trunk_dim + dim numbers, the gradients route as with the trunk alone,
/// and the policy file says so.
#[test]
fn state_trunk_concat_sets_the_state_beside_the_trunk() {
    threads();
    let mut c = state_trunk_cfg(6);
    c.hidden = vec![16, 16];
    c.state_trunk_concat = true;
    let obs = ObsSpec::State { dim: 5 };
    let mut a = Agent::new(&c, obs, 2, Device::Cpu, 3).unwrap();
    // The encoder's parameters are the trunk's alone; the heads read 6 + 5.
    assert_eq!(
        layout_of(&a, "encoder"),
        layout_of(
            &Agent::new(&state_trunk_cfg(6), obs, 2, Device::Cpu, 3).unwrap(),
            "encoder"
        )
    );
    assert_eq!(layout_of(&a, "critic")[0].1, vec![16, 11]);
    assert_eq!(layout_of(&a, "actor")[0].1, vec![16, 11]);
    check_routing(&c, obs);
    let s = TWO_STATES;
    let got = features_after_updates(&mut a, obs);
    let e = params_of(&a, "encoder", false);
    let t = trunk_by_hand(&e, &Tensor::from_slice(&s).view([2, 5]));
    let want: Vec<f32> = (0..2)
        .flat_map(|i| t[i * 6..(i + 1) * 6].iter().chain(&s[i * 5..(i + 1) * 5]))
        .copied()
        .collect();
    assert_eq!(got.len(), 22);
    assert_close(&got, &want, 1e-6);
    // With ELU layers too, the state beside the trunk is the state itself, not their output.
    let mut elu = c.clone();
    elu.state_encoder_hidden = vec![8];
    let b = Agent::new(&elu, obs, 2, Device::Cpu, 3).unwrap();
    let f = b.features(ObsRef::State(&s)).unwrap();
    assert_eq!(&f[6..11], &s[..5]);
    assert_eq!(&f[17..22], &s[5..]);
    // The policy file: the flag and the features' width, both ways.
    let d = policy_file::describe(&a, None);
    let enc = &d["architecture"]["encoder"];
    assert_eq!(
        (&enc["concat_state"], &enc["out"]),
        (&serde_json::json!(true), &serde_json::json!(11))
    );
    assert_eq!(d["architecture"]["actor"]["hidden"][0]["in"], 11);
    let plain = Agent::new(&state_trunk_cfg(6), obs, 2, Device::Cpu, 3).unwrap();
    let d = policy_file::describe(&plain, None);
    let enc = &d["architecture"]["encoder"];
    assert_eq!(
        (&enc["concat_state"], &enc["out"]),
        (&serde_json::json!(false), &serde_json::json!(6))
    );
    // The trunk's and the concatenated agent's descriptions differ, so one's files are
    // refused for the other.
    assert!(
        !policy_file::description_differences(
            &policy_file::describe(&a, None),
            &policy_file::describe(&plain, None)
        )
        .is_empty()
    );
    // It sets the state beside the trunk, so it needs the trunk.
    c.state_trunk = false;
    let e = Agent::new(&c, obs, 2, Device::Cpu, 1).err().unwrap();
    assert!(e.to_string().contains("state_trunk_concat"), "{e}");
}

/// Two states of 5 numbers, with entries of both signs and several scales.
const TWO_STATES: [f32; 10] = [0.5, -1.5, 2.0, 0.25, -3.0, 0.3, 0.0, 4.0, -2.5, 1.0];

/// `a`'s features of [`TWO_STATES`] after three updates on random batches of `obs`.
fn features_after_updates(a: &mut Agent, obs: ObsSpec) -> Vec<f32> {
    let mut rng = AgentRng::new(4);
    for _ in 0..3 {
        a.update(&random_batch(&mut rng, obs, 2, 8), 0).unwrap();
    }
    a.features(ObsRef::State(&TWO_STATES)).unwrap()
}

/// The state trunk's output tanh(LN(W x + b)) over `x`, from the encoder's weights `e`.
fn trunk_by_hand(e: &impl Fn(&str) -> Tensor, x: &Tensor) -> Vec<f32> {
    let h = dense(x, &e("trunk.linear.weight"), &e("trunk.linear.bias"));
    let t = layer_norm(&h, &e("trunk.ln.weight"), &e("trunk.ln.bias")).tanh();
    Vec::<f32>::try_from(t.view([-1])).unwrap()
}

fn assert_close(got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < tol, "{g} vs {w}");
    }
}

/// Dense layer by hand from exported weights.
/// A lookup of `group`'s parameters by name, in its target (`target`) or online copy, detached.
fn params_of<'a>(agent: &'a Agent, group: &str, target: bool) -> impl Fn(&str) -> Tensor + 'a {
    let g = agent
        .groups()
        .into_iter()
        .find(|(n, _)| *n == group)
        .unwrap()
        .1;
    let ps = if target { &g.target } else { &g.online };
    move |name: &str| {
        let i = ps.entries.iter().position(|e| e.name == name).unwrap();
        ps.views[i].detach()
    }
}

/// Names and shapes of a parameter group's online tensors.
fn layout_of(agent: &Agent, group: &str) -> Vec<(String, Vec<i64>)> {
    let g = agent.groups().into_iter().find(|(n, _)| *n == group);
    g.unwrap().1.online.layout()
}

fn dense(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
    x.matmul(&w.tr()) + b
}

/// The state default's TD target by hand: the target trunk's features of the next state, the
/// target actor on them, the twin target heads with a LayerNorm in each hidden layer
/// (biased variance, eps 1e-5, scaled by its weight and bias before the ReLU).
#[test]
fn td_target_by_hand() {
    td_target_by_hand_with(true, true);
}

/// The same target with the heads reading the state itself (no trunk).
#[test]
fn td_target_by_hand_critic_layer_norm_on_the_state() {
    td_target_by_hand_with(true, false);
}

/// The same target with neither the trunk nor the heads' LayerNorm.
#[test]
fn td_target_by_hand_plain_heads_on_the_state() {
    td_target_by_hand_with(false, false);
}

/// LayerNorm over the last dimension by hand.
fn layer_norm(x: &Tensor, w: &Tensor, b: &Tensor) -> Tensor {
    let mean = x.mean_dim(-1, true, Kind::Float);
    let var = (x - &mean).square().mean_dim(-1, true, Kind::Float);
    (x - mean) / (var + 1e-5).sqrt() * w + b
}

/// Hidden layer `i` of critic head `head` ("q1." or "q2.") by hand: linear, the LayerNorm
/// where the config has one, ReLU.
fn critic_hidden(
    q: &impl Fn(&str) -> Tensor,
    head: &str,
    x: &Tensor,
    i: usize,
    ln: bool,
) -> Tensor {
    let p = format!("{head}fc{i}");
    let h = dense(x, &q(&format!("{p}.weight")), &q(&format!("{p}.bias")));
    let h = if ln {
        layer_norm(
            &h,
            &q(&format!("{p}.ln.weight")),
            &q(&format!("{p}.ln.bias")),
        )
    } else {
        h
    };
    h.relu()
}

fn td_target_by_hand_with(critic_ln: bool, trunk: bool) {
    threads();
    let mut c = AgentConfig::preset(Preset::Default, false);
    assert!(c.critic_layer_norm && c.state_trunk && c.reward_scale == 0.1);
    c.critic_layer_norm = critic_ln;
    c.state_trunk = trunk;
    c.trunk_dim = 5;
    c.hidden = vec![8, 6];
    c.critic_action_layer = 1;
    c.twin_critics = true;
    c.target_noise = 0.0;
    c.reward_scale = 0.1;
    c.precision = Precision::Fp32;
    let obs = ObsSpec::State { dim: 3 };
    let mut agent = Agent::new(&c, obs, 2, Device::Cpu, 5).unwrap();
    let mut rng = AgentRng::new(9);
    let mut batch = random_batch(&mut rng, obs, 2, 4);
    // Move the targets away from init so that the test does not rely on init values.
    for _ in 0..3 {
        agent.update(&batch, 0).unwrap();
    }
    let gamma3 = 0.99f32.powi(3);
    batch.discount = vec![0.0, 1.0, gamma3, 0.5];
    batch.reward = vec![2.0, -1.0, 0.5, 3.0];
    let y = agent.td_target(&batch, 0).unwrap();

    // Hand computation from the target weights.
    let a = params_of(&agent, "actor", true);
    let q = params_of(&agent, "critic", true);
    let s2 = Tensor::from_slice(batch.next_obs.state().unwrap()).view([4, 3]);
    // The features: the target trunk's tanh(LN(W s' + b)), or the state itself.
    let s2 = if trunk {
        let e = params_of(&agent, "encoder", true);
        Tensor::from_slice(&trunk_by_hand(&e, &s2)).view([4, 5])
    } else {
        let groups = agent.groups();
        assert!(
            groups
                .iter()
                .all(|(n, set)| *n != "encoder" || set.online.layout().is_empty())
        );
        s2
    };
    let h = dense(&s2, &a("fc0.weight"), &a("fc0.bias")).relu();
    let h = dense(&h, &a("fc1.weight"), &a("fc1.bias")).relu();
    let mu = dense(&h, &a("out.weight"), &a("out.bias")).tanh();
    // LayerNorm is the critic's only: the actor has no such parameters.
    assert!(
        layout_of(&agent, "actor")
            .iter()
            .all(|(n, _)| !n.contains(".ln."))
    );
    // The updates above moved the LayerNorms' own parameters off their init.
    if critic_ln {
        for name in ["q1.fc0", "q1.fc1", "q2.fc0", "q2.fc1"] {
            let w = q(&format!("{name}.ln.weight"));
            assert!(
                !same(&w, &Tensor::ones_like(&w)),
                "{name}.ln.weight at init"
            );
        }
    }
    let head = |p: &str| {
        let h = critic_hidden(&q, p, &s2, 0, critic_ln);
        let h = Tensor::cat(&[&h, &mu], 1); // action joins after the first layer
        let h = critic_hidden(&q, p, &h, 1, critic_ln);
        dense(
            &h,
            &q(&format!("{p}out.weight")),
            &q(&format!("{p}out.bias")),
        )
    };
    let qmin = head("q1.").minimum(&head("q2.")).view([-1]);
    let qmin: Vec<f32> = Vec::try_from(&qmin).unwrap();
    for i in 0..4 {
        let want = 0.1 * batch.reward[i] + batch.discount[i] * qmin[i];
        assert!((y[i] - want).abs() < 1e-5, "sample {i}: {} vs {want}", y[i]);
    }
    // discount 0: the target is the scaled reward exactly.
    assert_eq!(y[0], 0.1 * 2.0);
    // discount 1: reward + full bootstrap.
    assert!((y[1] - (-0.1 + qmin[1])).abs() < 1e-5);
    assert!(qmin[1].abs() > 1e-4, "bootstrap term too small to test");
}

/// Critic head `head` ("q1." or "q2.") of `q` by hand on features `f` and actions `a`, the
/// action joining at `action_layer` (0: the input, 1: after the first hidden layer).
fn critic_head(
    q: &impl Fn(&str) -> Tensor,
    head: &str,
    f: &Tensor,
    a: &Tensor,
    action_layer: usize,
    ln: bool,
) -> Tensor {
    let mut h = if action_layer == 0 {
        Tensor::cat(&[f, a], 1)
    } else {
        f.shallow_clone()
    };
    for i in 0..2 {
        if i == action_layer && i > 0 {
            h = Tensor::cat(&[&h, a], 1);
        }
        h = critic_hidden(q, head, &h, i, ln);
    }
    dense(
        &h,
        &q(&format!("{head}out.weight")),
        &q(&format!("{head}out.bias")),
    )
}

fn mean_f(t: &Tensor) -> f32 {
    t.mean(Kind::Float).double_value(&[]) as f32
}

fn close(got: f32, want: f32, what: &str) {
    let tol = 1e-5 * want.abs().max(1.0);
    assert!((got - want).abs() < tol, "{what}: {got} vs {want} by hand");
}

/// The critic loss of an update is the sum over the twin heads of the mean squared error
/// against the TD target, and the actor loss `-mean Q1(s, mu(s))` plus the pre-tanh penalty,
/// each recomputed from the weights by hand. The likely slips give other values, and the test
/// checks that they do: the heads' MSEs averaged, `min(Q1, Q2)` or the mean of both heads in
/// the actor loss, the penalty left out.
fn check_losses(
    agent: &mut Agent,
    batch: &Batch,
    features: &dyn Fn(&Agent) -> Tensor,
    action_layer: usize,
    ln: bool,
    pre_tanh_l2: f32,
) {
    let (n, a) = (batch.size as i64, agent.action_dim() as i64);
    let y = Tensor::from_slice(&agent.td_target(batch, 0).unwrap()).view([n, 1]);
    let act = Tensor::from_slice(&batch.action).view([n, a]);

    // Critic: the online heads before the step, on (s, a).
    let f = features(agent);
    let (q1, q2) = {
        let q = params_of(agent, "critic", false);
        let head = |h: &str| critic_head(&q, h, &f, &act, action_layer, ln);
        (head("q1."), head("q2."))
    };
    let mse1 = mean_f(&(&q1 - &y).square());
    let mse2 = mean_f(&(&q2 - &y).square());
    // The first head's Q by hand is the agent's.
    let q1_agent = agent.q_values(batch.obs.view(), &batch.action).unwrap();
    close(
        q1_agent[0],
        Vec::<f32>::try_from(q1.view([-1])).unwrap()[0],
        "Q1",
    );
    let st = agent
        .update_parts(batch, 0, parts(true, false, false), true)
        .unwrap();
    let closs = st.critic_loss.unwrap();
    close(closs, mse1 + mse2, "critic loss");
    assert!(
        (closs - (mse1 + mse2) / 2.0).abs() > 1e-3 * closs,
        "averaged heads would pass"
    );
    close(st.q_mean.unwrap(), mean_f(&q1), "mean Q1");

    // Actor: after the critic step, on the critic's first head at mu(s). The second head is
    // moved below the first, so that a loss on min(Q1, Q2) would differ from one on Q1.
    shift_critic_param(agent, "q2.out.bias", -1.0);
    let pre = Tensor::from_slice(&agent.actor_pre_tanh(batch.obs.view()).unwrap()).view([n, a]);
    let mu = pre.tanh();
    let f = features(agent);
    let (q1, q2) = {
        let q = params_of(agent, "critic", false);
        let head = |h: &str| critic_head(&q, h, &f, &mu, action_layer, ln);
        (head("q1."), head("q2."))
    };
    let penalty = pre_tanh_l2 * mean_f(&pre.square());
    let want = -mean_f(&q1) + penalty;
    let st = agent
        .update_parts(batch, 0, parts(false, true, false), true)
        .unwrap();
    let aloss = st.actor_loss.unwrap();
    close(aloss, want, "actor loss");
    let tol = 10.0 * 1e-5 * want.abs().max(1.0);
    for (slip, v) in [
        ("min(Q1, Q2)", -mean_f(&q1.minimum(&q2)) + penalty),
        (
            "the mean of both heads",
            -mean_f(&((&q1 + &q2) / 2.0)) + penalty,
        ),
        ("no penalty", -mean_f(&q1)),
    ] {
        assert!((aloss - v).abs() > tol, "{slip} would pass: {aloss} vs {v}");
    }
}

/// The state default's losses by hand (the heads and the actor read the state trunk's
/// features, the action joins after the critic's first layer, LayerNorm in the heads, reward
/// scale 0.1 in the target). The features are the agent's own (its output by
/// [`Agent::features`], checked by hand in `state_trunk_features_by_hand`).
#[test]
fn losses_by_hand_state() {
    threads();
    let mut c = AgentConfig::preset(Preset::Default, false);
    assert!(c.critic_layer_norm && c.state_trunk && c.critic_action_layer == 1);
    assert_eq!(c.reward_scale, 0.1);
    c.hidden = vec![8, 6];
    c.trunk_dim = 5;
    c.target_noise = 0.0;
    // Large enough for the penalty to show beside the Q term.
    c.actor_pre_tanh_l2 = 0.5;
    c.precision = Precision::Fp32;
    let obs = ObsSpec::State { dim: 3 };
    let mut agent = Agent::new(&c, obs, 2, Device::Cpu, 5).unwrap();
    let mut rng = AgentRng::new(9);
    let mut batch = random_batch(&mut rng, obs, 2, 6);
    for _ in 0..3 {
        agent.update(&batch, 0).unwrap();
    }
    batch.reward = vec![2.0, -1.0, 0.5, 3.0, 0.0, 1.0];
    let view = batch.obs.view();
    let feats = |a: &Agent| Tensor::from_slice(&a.features(view).unwrap()).view([6, 5]);
    check_losses(&mut agent, &batch, &feats, 1, true, 0.5);
}

/// The pixel agent's losses by hand, through its random-shift augmentation: each image is
/// constant per channel, so every shift of it (with replicated edges) is the image itself and
/// the critic reads the features of the unshifted observations. The encoder is the agent's own
/// (its output by [`Agent::features`]); the heads, the sum over them and the actor loss are by
/// hand, with the pixel reward scale 0.1.
#[test]
fn losses_by_hand_pixels_with_augmentation() {
    threads();
    let (ch, h, w) = (9usize, 20usize, 20usize);
    let obs = px(ch, h, w);
    let mut c = small_pixel_cfg();
    assert!(c.augment && c.critic_layer_norm && c.critic_action_layer == 0);
    c.target_noise = 0.0;
    c.actor_pre_tanh_l2 = 0.5;
    c.precision = Precision::Fp32;
    assert_eq!(c.reward_scale, 0.1);
    let mut agent = Agent::new(&c, obs, 2, Device::Cpu, 6).unwrap();
    let n = 6;
    let mut rng = AgentRng::new(10);
    let mut batch = random_batch(&mut rng, obs, 2, n);
    let flat = |rng: &mut AgentRng| {
        let mut v = Vec::with_capacity(n * ch * h * w);
        for _ in 0..n * ch {
            let x = rng.below(256) as u8;
            v.extend(std::iter::repeat_n(x, h * w));
        }
        Obs::Pixels(v)
    };
    batch.obs = flat(&mut rng);
    batch.next_obs = flat(&mut rng);
    for _ in 0..3 {
        agent.update(&batch, 0).unwrap();
    }
    let view = batch.obs.view();
    let feats = |a: &Agent| {
        let d = a.features(view).unwrap();
        let k = d.len() as i64 / n as i64;
        Tensor::from_slice(&d).view([n as i64, k])
    };
    check_losses(&mut agent, &batch, &feats, 0, true, 0.5);
}

/// 1-D point mass: state (x, goal), x <- clip(x + 0.2 a, -1, 1), reward -|x - goal|, 20 steps.
#[test]
fn state_agent_learns_point_mass_fp32() {
    point_mass(Precision::Fp32);
}

/// `precision = bf16` (or `auto`) on a state agent: it is all MLP heads, so it computes in
/// fp32 and gives the same actions as an fp32 agent of the same seed.
#[test]
fn state_agent_computes_in_fp32_whatever_the_precision() {
    threads();
    let obs = ObsSpec::State { dim: 3 };
    let s = [0.3f32, -0.2, 0.9];
    let mut acts = Vec::new();
    for p in [Precision::Fp32, Precision::Bf16, Precision::Auto] {
        let mut c = AgentConfig::preset(Preset::Default, false);
        c.precision = p;
        let mut agent = Agent::new(&c, obs, 2, Device::Cpu, 11).unwrap();
        assert_eq!(agent.compute_kind(), Kind::Float, "{p:?}");
        acts.push(agent.act(ObsRef::State(&s), false, 0).unwrap());
    }
    assert_eq!(acts[0], acts[1]);
    assert_eq!(acts[0], acts[2]);
}

/// With LayerNorm in the critic heads it learns the same task.
#[test]
fn state_agent_learns_point_mass_critic_layer_norm() {
    point_mass_with(Precision::Fp32, "critic LayerNorm", |c| {
        c.critic_layer_norm = true
    });
}

/// Through the state trunk (the heads and the actor read tanh(LN(W s + b)), trained by the
/// critic alone) it learns the same task.
#[test]
fn state_agent_learns_point_mass_through_the_state_trunk() {
    point_mass_with(Precision::Fp32, "state trunk", |c| {
        c.state_trunk = true;
        c.trunk_dim = 16;
    });
}

/// With ELU layers before the state trunk (`state_encoder_hidden`) it learns it too.
#[test]
fn state_agent_learns_point_mass_through_elu_layers_and_the_trunk() {
    point_mass_with(Precision::Fp32, "ELU layers and the state trunk", |c| {
        c.state_trunk = true;
        c.trunk_dim = 16;
        c.state_encoder_hidden = vec![32];
    });
}

/// With the state beside the trunk's output (`state_trunk_concat`) it learns it too.
#[test]
fn state_agent_learns_point_mass_with_the_state_beside_the_trunk() {
    point_mass_with(Precision::Fp32, "the state beside the trunk", |c| {
        c.state_trunk = true;
        c.trunk_dim = 16;
        c.state_trunk_concat = true;
    });
}

fn point_mass(precision: Precision) {
    point_mass_with(precision, "the default", |_| {});
}

fn point_mass_with(precision: Precision, what: &str, tweak: impl Fn(&mut AgentConfig)) {
    threads();
    let mut c = AgentConfig::preset(Preset::Default, false);
    c.precision = precision;
    tweak(&mut c);
    c.hidden = vec![64, 64];
    c.actor_lr = 1e-3;
    c.critic_lr = 1e-3;
    c.std_start = 0.5;
    c.std_end = 0.1;
    c.std_steps = 2000;
    let gamma = 0.9f32;
    let obs = ObsSpec::State { dim: 2 };
    let mut agent = Agent::new(&c, obs, 1, Device::Cpu, 11).unwrap();
    // A state agent is all MLP heads: it computes in fp32 whatever the precision asked for.
    assert_eq!(agent.compute_kind(), Kind::Float);
    let mut env_rng = AgentRng::new(12);
    let mut buf: Vec<([f32; 2], f32, f32, [f32; 2])> = Vec::new();
    let episode = 20;
    let mut s = [0f32; 2];
    let steps = 3000u64;
    for t in 0..steps {
        if t % episode == 0 {
            s = [
                env_rng.uniform_range(-1.0, 1.0) as f32,
                env_rng.uniform_range(-0.5, 0.5) as f32,
            ];
            agent.reset_noise();
        }
        let a = if t < 200 {
            agent.random_action()[0]
        } else {
            agent.act(ObsRef::State(&s), true, t).unwrap()[0]
        };
        let x = (s[0] + 0.2 * a).clamp(-1.0, 1.0);
        let r = -(x - s[1]).abs();
        let s2 = [x, s[1]];
        buf.push((s, a, r, s2));
        s = s2;
        if buf.len() >= 64 {
            let n = 64;
            let mut b = Batch {
                size: n,
                obs: Obs::State(Vec::with_capacity(2 * n)),
                next_obs: Obs::State(Vec::with_capacity(2 * n)),
                action: Vec::with_capacity(n),
                reward: Vec::with_capacity(n),
                discount: vec![gamma; n],
                ids: (0..n as u64).collect(),
            };
            let (Obs::State(obs), Obs::State(next_obs)) = (&mut b.obs, &mut b.next_obs) else {
                unreachable!("a state batch")
            };
            for _ in 0..n {
                let (o, a, r, o2) = buf[env_rng.below(buf.len() as u64) as usize];
                obs.extend_from_slice(&o);
                next_obs.extend_from_slice(&o2);
                b.action.push(a);
                b.reward.push(r);
            }
            agent.update(&b, t).unwrap();
        }
    }
    // Evaluate the deterministic policy.
    let mut eval_rng = AgentRng::new(99);
    let (mut dist, mut ret, mut rand_dist) = (0f32, 0f32, 0f32);
    let n_eval = 50;
    for _ in 0..n_eval {
        let mut s = [
            eval_rng.uniform_range(-1.0, 1.0) as f32,
            eval_rng.uniform_range(-0.5, 0.5) as f32,
        ];
        let mut sr = s;
        for _ in 0..episode {
            let a = agent.act(ObsRef::State(&s), false, steps).unwrap()[0];
            s[0] = (s[0] + 0.2 * a).clamp(-1.0, 1.0);
            ret += -(s[0] - s[1]).abs();
            sr[0] = (sr[0] + 0.2 * agent.random_action()[0]).clamp(-1.0, 1.0);
        }
        dist += (s[0] - s[1]).abs();
        rand_dist += (sr[0] - sr[1]).abs();
    }
    let (dist, ret, rand_dist) = (
        dist / n_eval as f32,
        ret / n_eval as f32,
        rand_dist / n_eval as f32,
    );
    eprintln!(
        "point mass {precision:?}, {what}: final |x - goal| {dist:.3} (random {rand_dist:.3}), return {ret:.2}"
    );
    assert!(
        dist < 0.08,
        "final distance {dist} (random policy {rand_dist})"
    );
    // A random policy scores about -10; a greedy one about -0.7.
    assert!(ret > -1.5, "return {ret}");
}

/// Synthetic pixels: one bright 3x3 square on a dark noisy background; the reward is the
/// square's horizontal position in [0, 1] (plus the action's sign, so the action matters).
/// With discount 0 the critic must regress Q(s, a) = r from pixels.
#[test]
fn pixel_critic_fits_square_position_fp32() {
    pixel_critic(Precision::Fp32);
}

#[test]
fn pixel_critic_fits_square_position_bf16() {
    pixel_critic(Precision::Bf16);
}

fn pixel_critic(precision: Precision) {
    threads();
    let (c, h, w) = (9usize, 20usize, 20usize);
    let obs = px(c, h, w);
    let mut cfg = small_pixel_cfg();
    cfg.augment = false;
    cfg.reward_scale = 1.0;
    cfg.critic_lr = 1e-3;
    cfg.precision = precision;
    let mut agent = Agent::new(&cfg, obs, 1, Device::Cpu, 3).unwrap();
    let want = if precision == Precision::Bf16 {
        Kind::BFloat16
    } else {
        Kind::Float
    };
    assert_eq!(agent.compute_kind(), want);
    let mut rng = AgentRng::new(4);
    let make = |rng: &mut AgentRng, n: usize| {
        let mut img = vec![0u8; n * c * h * w];
        let mut act = Vec::with_capacity(n);
        let mut rew = Vec::with_capacity(n);
        for i in 0..n {
            let (y0, x0) = (
                rng.below((h - 3) as u64) as usize,
                rng.below((w - 3) as u64) as usize,
            );
            for ch in 0..c {
                for yy in 0..h {
                    for xx in 0..w {
                        let inside = (y0..y0 + 3).contains(&yy) && (x0..x0 + 3).contains(&xx);
                        img[((i * c + ch) * h + yy) * w + xx] =
                            if inside { 255 } else { rng.below(40) as u8 };
                    }
                }
            }
            let a = rng.uniform_range(-1.0, 1.0) as f32;
            act.push(a);
            rew.push(x0 as f32 / (w - 3) as f32 + 0.25 * a.signum());
        }
        (img, act, rew)
    };
    let n = 32;
    for _ in 0..400 {
        let (img, action, reward) = make(&mut rng, n);
        let b = Batch {
            size: n,
            next_obs: Obs::Pixels(img.clone()),
            obs: Obs::Pixels(img),
            action,
            reward,
            discount: vec![0.0; n],
            ids: (0..n as u64).collect(),
        };
        agent.update(&b, 0).unwrap();
    }
    let (img, action, reward) = make(&mut rng, 200);
    let q = agent.q_values(ObsRef::Pixels(&img), &action).unwrap();
    let mean = reward.iter().sum::<f32>() / 200.0;
    let var = reward.iter().map(|r| (r - mean).powi(2)).sum::<f32>() / 200.0;
    let mse = q
        .iter()
        .zip(&reward)
        .map(|(q, r)| (q - r).powi(2))
        .sum::<f32>()
        / 200.0;
    eprintln!("pixel critic {precision:?}: held-out mse {mse:.4}, target variance {var:.4}");
    assert!(
        mse < 0.15 * var,
        "critic explains too little: mse {mse} vs variance {var}"
    );
}

fn assert_same_state(a: &Agent, b: &Agent) {
    let (sa, sb) = (snapshot(a), snapshot(b));
    assert_eq!(sa.len(), sb.len());
    for ((na, ta), (nb, tb)) in sa.iter().zip(&sb) {
        assert_eq!(na, nb);
        for k in 0..4 {
            assert!(same(&ta[k], &tb[k]), "{na} buffer {k} differs");
        }
    }
    for ((_, ga), (_, gb)) in a.groups().iter().zip(b.groups().iter()) {
        assert_eq!(ga.adam.step, gb.adam.step);
        assert!(same(&ga.online.buf, &gb.online.buf) && same(&ga.target.buf, &gb.target.buf));
    }
    assert_eq!(a.updates(), b.updates());
}

fn roundtrip(cfg: &AgentConfig, obs: ObsSpec) {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("agent.safetensors");
    let mut a = Agent::new(cfg, obs, 2, Device::Cpu, 21).unwrap();
    let mut rng = AgentRng::new(22);
    let batches: Vec<Batch> = (0..6).map(|_| random_batch(&mut rng, obs, 2, 8)).collect();
    for b in &batches[..3] {
        a.update(b, 10).unwrap();
    }
    let o = vec![7u8; obs.numel()];
    let of = vec![0.3f32; obs.numel()];
    let one = if obs.is_pixels() {
        ObsRef::Pixels(&o)
    } else {
        ObsRef::State(&of)
    };
    a.act(one, true, 5).unwrap(); // moves OU / RNG state
    a.save(&path).unwrap();
    let mut b = Agent::new(cfg, obs, 2, Device::Cpu, 999).unwrap();
    b.load(&path).unwrap();
    assert_same_state(&a, &b);
    // RNG and noise restored: the same exploratory actions and further updates.
    assert_eq!(a.act(one, true, 6).unwrap(), b.act(one, true, 6).unwrap());
    assert_eq!(a.random_action(), b.random_action());
    for bt in &batches[3..] {
        let (sa, sb) = (a.update(bt, 20).unwrap(), b.update(bt, 20).unwrap());
        assert_eq!(format!("{sa:?}"), format!("{sb:?}"));
    }
    assert_same_state(&a, &b);
    // The policy export has the acting weights under PyTorch names.
    let pol = dir.path().join("policy.safetensors");
    a.save_policy_safetensors(&pol, None).unwrap();
    let t = Tensor::read_safetensors(&pol).unwrap();
    assert!(t.iter().any(|(n, _)| n == "actor.out.weight"));
    assert!(
        t.iter()
            .all(|(n, _)| n.starts_with("encoder.") || n.starts_with("actor."))
    );
    // Its metadata alone rebuilds the policy, which acts bit for bit like the trained one.
    let (mut c, meta) = policy_file::agent_from_file(&pol, Device::Cpu).unwrap();
    assert_eq!(meta["format"], policy_file::FORMAT);
    assert_eq!(c.obs_spec(), obs);
    assert_eq!(c.act(one, false, 0).unwrap(), a.act(one, false, 0).unwrap());
    let layers = meta["architecture"]["actor"]["hidden"].as_array().unwrap();
    assert_eq!(layers.len(), cfg.hidden.len());
    for name in t.iter().map(|(n, _)| n) {
        assert!(
            meta.to_string().contains(&format!("\"{name}\"")),
            "{name} not described"
        );
    }
    // A file without metadata (older runs) still loads into an agent built from the config.
    let old = dir.path().join("old_policy.safetensors");
    Tensor::write_safetensors(&t, &old).unwrap();
    assert!(policy_file::read_metadata(&old).unwrap().is_none());
    let e = policy_file::agent_from_file(&old, Device::Cpu)
        .err()
        .unwrap();
    assert!(e.to_string().contains("config.toml"), "{e}");
    let mut d = Agent::new(cfg, obs, 2, Device::Cpu, 31).unwrap();
    policy_file::load_weights(&mut d, &old).unwrap();
    assert_eq!(d.act(one, false, 0).unwrap(), a.act(one, false, 0).unwrap());
}

#[test]
fn checkpoint_roundtrip_is_bit_identical() {
    threads();
    roundtrip(&small_pixel_cfg(), px(9, 20, 20));
    let mut drq = small_pixel_cfg();
    drq.actor_trunk = true;
    roundtrip(&drq, px(9, 20, 20));
    let mut ln = small_pixel_cfg();
    ln.critic_layer_norm = true;
    roundtrip(&ln, px(9, 20, 20));
    // bf16 asked for, not left to `auto`: the round trip runs on every CPU (emulated where
    // there are no bf16 units).
    let mut bf16 = small_pixel_cfg();
    bf16.precision = Precision::Bf16;
    roundtrip(&bf16, px(9, 20, 20));
    let mut paper = AgentConfig::preset(Preset::Paper, true);
    paper.hidden = vec![16, 16];
    roundtrip(&paper, px(9, 16, 16));
    roundtrip(
        &AgentConfig::preset(Preset::Paper, false),
        ObsSpec::State { dim: 5 },
    );
    let mut trunk = state_trunk_cfg(50);
    trunk.hidden = vec![16, 16];
    roundtrip(&trunk, ObsSpec::State { dim: 5 });
    trunk.state_encoder_hidden = vec![12, 10];
    roundtrip(&trunk, ObsSpec::State { dim: 5 });
    trunk.state_trunk_concat = true;
    roundtrip(&trunk, ObsSpec::State { dim: 5 });
    trunk.exploration = Exploration::Colored;
    roundtrip(&trunk, ObsSpec::State { dim: 5 });
}

/// Lag-1 autocorrelation of a series about zero.
fn lag1(x: &[f32]) -> f32 {
    let sq: f32 = x.iter().map(|v| v * v).sum();
    x.windows(2).map(|w| w[0] * w[1]).sum::<f32>() / sq
}

/// Colored exploration: the noise added to the policy's action has the schedule's std and
/// keeps its sign from step to step (white Gaussian noise of the same std does not), a new
/// sequence starts at every episode, and a checkpoint taken inside an episode resumes the
/// same noise, across the end of the sequence too.
#[test]
fn colored_exploration_is_correlated_in_time_and_resumes_exactly() {
    threads();
    let obs = ObsSpec::State { dim: 5 };
    let mut cfg = state_trunk_cfg(8);
    cfg.hidden = vec![16, 16];
    cfg.std_start = 0.2;
    cfg.std_end = 0.2;
    let state = vec![0.3f32; 5];
    let one = ObsRef::State(&state);
    // The noise of five episodes of 200 agent steps, as the exploring action minus the
    // policy's own (the std keeps the sum inside the action bounds).
    let noise = |exploration| {
        let mut c = cfg.clone();
        c.exploration = exploration;
        let mut a = Agent::new(&c, obs, 1, Device::Cpu, 3).unwrap();
        a.set_noise_horizon(200);
        let mu = a.act(one, false, 0).unwrap()[0];
        let mut out = Vec::new();
        for _ in 0..5 {
            a.reset_noise();
            out.extend((0..200).map(|_| a.act(one, true, 30_000).unwrap()[0] - mu));
        }
        out
    };
    let (colored, white) = (noise(Exploration::Colored), noise(Exploration::Gaussian));
    for (name, x) in [("colored", &colored), ("white", &white)] {
        let sd = (x.iter().map(|v| v * v).sum::<f32>() / x.len() as f32).sqrt();
        assert!((0.15..0.25).contains(&sd), "{name}: std {sd}");
    }
    assert!(lag1(&colored) > 0.5, "colored lag-1 {}", lag1(&colored));
    assert!(lag1(&white).abs() < 0.15, "white lag-1 {}", lag1(&white));
    // Episodes draw different sequences.
    assert_ne!(colored[..200], colored[200..400]);

    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("agent.safetensors");
    cfg.exploration = Exploration::Colored;
    let mut a = Agent::new(&cfg, obs, 1, Device::Cpu, 4).unwrap();
    a.set_noise_horizon(200);
    // Saved before any exploring step, it loads with no sequence yet.
    a.save(&path).unwrap();
    let mut b = Agent::new(&cfg, obs, 1, Device::Cpu, 5).unwrap();
    b.set_noise_horizon(200);
    b.load(&path).unwrap();
    assert_eq!(a.act(one, true, 0).unwrap(), b.act(one, true, 0).unwrap());
    for _ in 0..150 {
        a.act(one, true, 0).unwrap();
    }
    a.save(&path).unwrap();
    b.load(&path).unwrap();
    for i in 0..100 {
        assert_eq!(
            a.act(one, true, 0).unwrap(),
            b.act(one, true, 0).unwrap(),
            "step {i} after the resume"
        );
    }
    // The same checkpoint in an agent of another horizon or exploration is an error.
    let mut short = Agent::new(&cfg, obs, 1, Device::Cpu, 5).unwrap();
    short.set_noise_horizon(100);
    let e = short.load(&path).err().unwrap().to_string();
    assert!(e.contains("colored noise"), "{e}");
    let mut gauss = cfg.clone();
    gauss.exploration = Exploration::Gaussian;
    let e = Agent::new(&gauss, obs, 1, Device::Cpu, 5)
        .unwrap()
        .load(&path)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("colored"), "{e}");
}

#[test]
fn bad_checkpoints_are_errors() {
    threads();
    let dir = tempfile::tempdir().unwrap();
    let cfg = small_pixel_cfg();
    let obs = px(9, 20, 20);
    let mut a = Agent::new(&cfg, obs, 2, Device::Cpu, 1).unwrap();
    let before = snapshot(&a);
    let check = |a: &mut Agent, p: &std::path::Path, what: &str| {
        let e = a.load(p).expect_err(what);
        assert!(matches!(e, AgentError::Checkpoint { .. }), "{what}: {e}");
        eprintln!("{what}: {e}");
    };
    // Missing file, garbage, truncated, foreign safetensors, other architecture.
    check(&mut a, &dir.path().join("nope"), "missing");
    let garbage = dir.path().join("garbage");
    std::fs::write(&garbage, b"definitely not a checkpoint").unwrap();
    check(&mut a, &garbage, "garbage");
    let good = dir.path().join("good");
    a.save(&good).unwrap();
    let bytes = std::fs::read(&good).unwrap();
    let trunc = dir.path().join("trunc");
    std::fs::write(&trunc, &bytes[..bytes.len() / 2]).unwrap();
    check(&mut a, &trunc, "truncated");
    let foreign = dir.path().join("foreign");
    Tensor::write_safetensors(
        &[("weight", Tensor::zeros([3], (Kind::Float, Device::Cpu)))],
        &foreign,
    )
    .unwrap();
    check(&mut a, &foreign, "foreign");
    let mut other_cfg = cfg.clone();
    other_cfg.hidden = vec![32, 16];
    let other = Agent::new(&other_cfg, obs, 2, Device::Cpu, 1).unwrap();
    let op = dir.path().join("other");
    other.save(&op).unwrap();
    check(&mut a, &op, "other architecture");
    let state = Agent::new(
        &AgentConfig::preset(Preset::Default, false),
        ObsSpec::State { dim: 5 },
        2,
        Device::Cpu,
        1,
    )
    .unwrap();
    let sp = dir.path().join("state");
    state.save(&sp).unwrap();
    check(&mut a, &sp, "state checkpoint into pixel agent");
    // Nothing was modified by the failed loads.
    let after = snapshot(&a);
    for ((n, x), (_, y)) in before.iter().zip(&after) {
        for k in 0..4 {
            assert!(same(&x[k], &y[k]), "{n} modified by a failed load");
        }
    }
    // And the good file still loads.
    a.load(&good).unwrap();
}

#[test]
fn same_seed_same_first_100_updates() {
    threads();
    for (cfg, obs) in [
        (small_pixel_cfg(), px(9, 16, 16)),
        (
            AgentConfig::preset(Preset::Default, false),
            ObsSpec::State { dim: 5 },
        ),
    ] {
        let mut a = Agent::new(&cfg, obs, 1, Device::Cpu, 42).unwrap();
        let mut b = Agent::new(&cfg, obs, 1, Device::Cpu, 42).unwrap();
        let mut c = Agent::new(&cfg, obs, 1, Device::Cpu, 43).unwrap();
        assert!(
            !same(&a.groups()[0].1.online.data, &c.groups()[0].1.online.data)
                || obs == ObsSpec::State { dim: 5 }
        );
        assert!(!same(
            &a.groups()[1].1.online.data,
            &c.groups()[1].1.online.data
        ));
        let mut rng = AgentRng::new(7);
        let mut other_losses = false;
        for i in 0..100 {
            let batch = random_batch(&mut rng, obs, 1, 16);
            let (sa, sb) = (a.update(&batch, i).unwrap(), b.update(&batch, i).unwrap());
            let bits = |v: Option<f32>| v.expect("an update with every part").to_bits();
            assert_eq!(bits(sa.critic_loss), bits(sb.critic_loss), "update {i}");
            assert_eq!(bits(sa.actor_loss), bits(sb.actor_loss), "update {i}");
            assert_eq!(bits(sa.q_mean), bits(sb.q_mean), "update {i}");
            // Another seed on the same batches: another run.
            let sc = c.update(&batch, i).unwrap();
            other_losses |= bits(sc.critic_loss) != bits(sa.critic_loss);
        }
        assert_same_state(&a, &b);
        assert!(
            other_losses,
            "seed 43 gave the losses of seed 42 at every update"
        );
        let actor = |x: &Agent| x.groups()[1].1.online.data.copy();
        assert!(
            !same(&actor(&a), &actor(&c)),
            "seed 43 ended with seed 42's weights"
        );
    }
}

#[test]
fn bad_inputs_are_errors_not_panics() {
    threads();
    let obs = px(9, 16, 16);
    let mut a = Agent::new(&small_pixel_cfg(), obs, 2, Device::Cpu, 1).unwrap();
    assert!(a.act(ObsRef::Pixels(&[0u8; 10]), false, 0).is_err());
    assert!(a.act(ObsRef::State(&[0.0; 5]), false, 0).is_err());
    let mut rng = AgentRng::new(1);
    let mut b = random_batch(&mut rng, obs, 2, 4);
    b.action.pop();
    assert!(matches!(a.update(&b, 0), Err(AgentError::Shape(_))));
    let mut b = random_batch(&mut rng, obs, 2, 4);
    b.size = 5;
    assert!(a.update(&b, 0).is_err());
    let mut cfg = small_pixel_cfg();
    cfg.tau = 0.0;
    assert!(Agent::new(&cfg, obs, 2, Device::Cpu, 1).is_err());
    assert!(Agent::new(&small_pixel_cfg(), px(9, 2, 2), 2, Device::Cpu, 1).is_err());
    assert!(Agent::new(&small_pixel_cfg(), obs, 0, Device::Cpu, 1).is_err());
    // Actions are always clamped.
    let mut s = Agent::new(
        &AgentConfig::preset(Preset::Default, false),
        ObsSpec::State { dim: 5 },
        3,
        Device::Cpu,
        1,
    )
    .unwrap();
    for step in 0..50 {
        let act = s
            .act(ObsRef::State(&[100.0, -100.0, 3.0, 0.0, 1.0]), true, step)
            .unwrap();
        assert_eq!(act.len(), 3);
        assert!(act.iter().all(|x| (-1.0..=1.0).contains(x)));
        let r = s.random_action();
        assert!(r.iter().all(|x| (-1.0..=1.0).contains(x)));
    }
}

/// Channels-last and bf16 change the arithmetic, not the function: the same weights give
/// (nearly) the same Q values and actions.
#[test]
fn layouts_and_precisions_agree() {
    threads();
    let obs = px(9, 20, 20);
    let mut rng = AgentRng::new(5);
    let batch = random_batch(&mut rng, obs, 2, 6);
    let mut outs = Vec::new();
    for (prec, cl) in [
        (Precision::Fp32, false),
        (Precision::Fp32, true),
        (Precision::Bf16, false),
        (Precision::Bf16, true),
    ] {
        let mut c = small_pixel_cfg();
        c.precision = prec;
        c.channels_last = cl;
        let mut a = Agent::new(&c, obs, 2, Device::Cpu, 8).unwrap();
        let q = a.q_values(batch.obs.view(), &batch.action).unwrap();
        let mu = a
            .act(
                ObsRef::Pixels(&batch.obs.pixels().unwrap()[..obs.numel()]),
                false,
                0,
            )
            .unwrap();
        outs.push((prec, cl, q, mu));
    }
    let (_, _, q0, mu0) = &outs[0];
    let scale = q0.iter().map(|v| v.abs()).fold(1e-3f32, f32::max);
    for (prec, cl, q, mu) in &outs[1..] {
        let tol = if *prec == Precision::Bf16 { 0.05 } else { 1e-4 };
        for (a, b) in q.iter().zip(q0) {
            assert!(
                (a - b).abs() <= tol * scale,
                "{prec:?} cl={cl}: q {a} vs {b}"
            );
        }
        for (a, b) in mu.iter().zip(mu0) {
            assert!(
                (a - b).abs() <= tol.max(1e-5),
                "{prec:?} cl={cl}: mu {a} vs {b}"
            );
        }
    }
}

/// With a critic that prefers ever larger actions (reward = action, no bootstrap), the plain
/// actor loss drives the tanh into deep saturation; the pre-tanh penalty stops it at a few
/// units, where the policy can still move.
#[test]
fn pre_tanh_penalty_keeps_the_actor_out_of_saturation() {
    threads();
    let obs = ObsSpec::State { dim: 5 };
    let run = |l2: f64| -> f32 {
        let mut c = AgentConfig::preset(Preset::Default, false);
        c.hidden = vec![32, 32];
        c.actor_pre_tanh_l2 = l2;
        c.actor_lr = 1e-2;
        c.critic_lr = 1e-3;
        let mut agent = Agent::new(&c, obs, 1, Device::Cpu, 0).unwrap();
        let mut rng = AgentRng::new(5);
        let mut b = random_batch(&mut rng, obs, 1, 64);
        b.reward = b.action.clone();
        b.discount = vec![0.0; 64];
        for _ in 0..300 {
            agent
                .update_parts(&b, 0, parts(true, false, false), false)
                .unwrap();
        }
        for _ in 0..500 {
            agent
                .update_parts(&b, 0, parts(false, true, false), false)
                .unwrap();
        }
        let pre = agent.actor_pre_tanh(b.obs.view()).unwrap();
        pre.iter().map(|p| p.abs()).sum::<f32>() / pre.len() as f32
    };
    let (free, reg) = (run(0.0), run(1e-3));
    eprintln!("mean |pre-tanh|: no penalty {free}, penalty 1e-3 {reg}");
    assert!(
        free > 7.0,
        "the unregularised actor did not saturate: {free}"
    );
    assert!(reg > 1.5 && reg < 5.0, "regularised actor at {reg}");
}

#[test]
fn policy_weights_copy_acts_exactly_like_the_source() {
    threads();
    let mut rng = AgentRng::new(7);
    for (cfg, obs) in [
        (small_pixel_cfg(), px(9, 24, 24)),
        (
            {
                let mut c = AgentConfig::preset(Preset::Paper, false);
                c.hidden = vec![16, 16];
                c
            },
            ObsSpec::State { dim: 5 },
        ),
    ] {
        let mut src = Agent::new(&cfg, obs, 2, Device::Cpu, 1).unwrap();
        for _ in 0..3 {
            let b = random_batch(&mut rng, obs, 2, 8);
            src.update(&b, 1_000_000).unwrap();
        }
        let mut copy = Agent::new(&cfg, obs, 2, Device::Cpu, 2).unwrap();
        let b = random_batch(&mut rng, obs, 2, 1);
        let one = b.obs.view();
        let want = src.act(one, false, 0).unwrap();
        assert_ne!(copy.act(one, false, 0).unwrap(), want, "{obs:?}");
        copy.load_policy_weights(&src.policy_weights()).unwrap();
        assert_eq!(copy.act(one, false, 0).unwrap(), want, "{obs:?}");
        // the weights are a copy: training the source does not move the copy
        let b2 = random_batch(&mut rng, obs, 2, 8);
        src.update(&b2, 1_000_000).unwrap();
        assert_eq!(copy.act(one, false, 0).unwrap(), want, "{obs:?}");
    }
    // weights of another architecture are refused and change nothing
    let cfg = small_pixel_cfg();
    let mut other = cfg.clone();
    other.hidden = vec![16, 16];
    let a = Agent::new(&cfg, px(9, 24, 24), 2, Device::Cpu, 1).unwrap();
    let mut b = Agent::new(&other, px(9, 24, 24), 2, Device::Cpu, 1).unwrap();
    let before = snapshot(&b);
    assert!(matches!(
        b.load_policy_weights(&a.policy_weights()),
        Err(AgentError::Shape(_))
    ));
    for ((_, x), (_, y)) in before.iter().zip(snapshot(&b).iter()) {
        assert!(same(&x[0], &y[0]));
    }
}

/// The configurations of the format-1 fixtures (as in tests/fixtures/generate_v1.rs).
fn v1_fixture_cfgs() -> Vec<(&'static str, AgentConfig)> {
    let mut d = AgentConfig::preset(Preset::Default, true);
    d.hidden = vec![16, 16];
    d.trunk_dim = 8;
    d.conv_filters = 4;
    d.actor_trunk = true;
    // Format 1 has no LayerNorm in the critic heads.
    d.critic_layer_norm = false;
    d.precision = Precision::Fp32;
    let mut p = AgentConfig::preset(Preset::Paper, true);
    p.hidden = vec![16, 16];
    p.conv_filters = 4;
    p.critic_action_layer = 0;
    p.precision = Precision::Fp32;
    vec![("default_actor_trunk", d), ("paper_action_at_input", p)]
}

fn close_all(what: &str, got: &[f32], want: &serde_json::Value) {
    let want: Vec<f32> = want
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap() as f32)
        .collect();
    assert_eq!(got.len(), want.len(), "{what}");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        // Summation order differs (measured: at most 2.2e-7); without the migration the
        // smallest of these maxima is 1.5e-4.
        let rel = (g - w).abs() / (1e-3 + w.abs());
        assert!(
            rel < 1e-5,
            "{what}[{i}]: {g} vs {w} (format 1), rel {rel:e}"
        );
    }
}

/// Checkpoints of format 1, whose conv features were flattened in (C, H, W) order, load into
/// format 2 ((H, W, C), a free view of channels-last activations) and compute the same
/// function: policy, Q, TD targets (target networks) and one update later (Adam moments) all
/// match what the format-1 code computed. The fixtures and those numbers were written by the
/// format-1 code (tests/fixtures/generate_v1.rs): a shared encoder with trunks in the critic
/// and the actor, and the paper's trunk-less separate encoders with the action at the input.
#[test]
fn format1_checkpoints_load_with_the_same_function() {
    threads();
    let obs = px(9, 16, 16);
    let n = obs.numel();
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures");
    for (name, cfg) in v1_fixture_cfgs() {
        let mut rng = AgentRng::new(11);
        for _ in 0..3 {
            random_batch(&mut rng, obs, 2, 8);
        }
        let probe = random_batch(&mut rng, obs, 2, 4);
        let batch = random_batch(&mut rng, obs, 2, 8);
        let want: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.join(format!("v1_{name}.json"))).unwrap(),
        )
        .unwrap();
        let mut agent = Agent::new(&cfg, obs, 2, Device::Cpu, 99).unwrap();
        assert!(!agent.conv_reading_weights().is_empty(), "{name}");
        agent
            .load(&dir.join(format!("v1_{name}.ckpt")))
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let record = |agent: &mut Agent| {
            let acts: Vec<f32> = (0..4)
                .flat_map(|i| {
                    agent
                        .act(
                            ObsRef::Pixels(&probe.obs.pixels().unwrap()[i * n..(i + 1) * n]),
                            false,
                            0,
                        )
                        .unwrap()
                })
                .collect();
            let q = agent.q_values(probe.obs.view(), &probe.action).unwrap();
            (acts, q)
        };
        let (a0, q0) = record(&mut agent);
        close_all(&format!("{name} actions"), &a0, &want["acts"]);
        close_all(&format!("{name} q"), &q0, &want["q"]);
        let y = agent.td_target(&batch, 5).unwrap();
        close_all(&format!("{name} td_target"), &y, &want["td_target"]);
        agent.update(&batch, 5).unwrap();
        let (a1, q1) = record(&mut agent);
        close_all(
            &format!("{name} actions after update"),
            &a1,
            &want["acts_after_update"],
        );
        close_all(
            &format!("{name} q after update"),
            &q1,
            &want["q_after_update"],
        );
        // Saved again, it is format 2 and reloads bit-identically.
        let tmp = std::env::temp_dir().join(format!("ddpg-v2-{name}-{}.ckpt", std::process::id()));
        agent.save(&tmp).unwrap();
        let mut again = Agent::new(&cfg, obs, 2, Device::Cpu, 3).unwrap();
        again.load(&tmp).unwrap();
        assert_same_state(&agent, &again);
        let _ = std::fs::remove_file(&tmp);
    }
}

/// Q of a pixel agent by hand from its weights: the conv output is flattened in (H, W, C)
/// order (the order of exported policies and of checkpoint format 2), with either memory
/// layout; the (C, H, W) order gives a different Q, so the test tells them apart.
#[test]
fn pixel_q_by_hand_flattens_conv_features_hwc() {
    threads();
    let obs = px(9, 16, 16);
    for channels_last in [true, false] {
        let mut c = small_pixel_cfg();
        c.precision = Precision::Fp32;
        c.channels_last = channels_last;
        let agent = Agent::new(&c, obs, 2, Device::Cpu, 4).unwrap();
        let mut rng = AgentRng::new(3);
        let b = random_batch(&mut rng, obs, 2, 3);
        let got = agent.q_values(b.obs.view(), &b.action).unwrap();

        let (e, q) = (
            params_of(&agent, "encoder", false),
            params_of(&agent, "critic", false),
        );
        let x = Tensor::from_slice(b.obs.pixels().unwrap())
            .view([3, 9, 16, 16])
            .to_kind(Kind::Float)
            / 255.0;
        let mut h = match c.pixel_range {
            ddpg_pixels::agent::PixelRange::Centered => x - 0.5,
            ddpg_pixels::agent::PixelRange::ZeroOne => x,
        };
        for (i, &s) in c.conv_strides.iter().enumerate() {
            let (w, bias) = (e(&format!("conv{i}.weight")), e(&format!("conv{i}.bias")));
            let s = s as i64;
            h = h.conv2d(&w, Some(&bias), [s, s], [0, 0], [1, 1], 1).relu();
        }
        let q_of = |flat: Tensor| {
            let t = c.trunk_dim as i64;
            let f = dense(&flat, &e("trunk.linear.weight"), &e("trunk.linear.bias"))
                .layer_norm(
                    [t],
                    Some(&e("trunk.ln.weight")),
                    Some(&e("trunk.ln.bias")),
                    1e-5,
                    true,
                )
                .tanh();
            assert_eq!(c.critic_action_layer, 0);
            let a = Tensor::from_slice(&b.action).view([3, 2]);
            let h = Tensor::cat(&[f, a], 1);
            let h = critic_hidden(&q, "q1.", &h, 0, c.critic_layer_norm);
            let h = critic_hidden(&q, "q1.", &h, 1, c.critic_layer_norm);
            let out = dense(&h, &q("q1.out.weight"), &q("q1.out.bias")).view([-1]);
            Vec::<f32>::try_from(&out).unwrap()
        };
        let hwc = q_of(h.permute([0, 2, 3, 1]).flatten(1, -1));
        let chw = q_of(h.flatten(1, -1));
        for i in 0..3 {
            assert!(
                (got[i] - hwc[i]).abs() < 1e-5,
                "channels_last {channels_last}, sample {i}: {} vs {} by hand",
                got[i],
                hwc[i]
            );
        }
        let apart = (0..3).map(|i| (hwc[i] - chw[i]).abs()).fold(0f32, f32::max);
        assert!(
            apart > 1e-3,
            "the two orders agree ({apart}): test too weak"
        );
    }
}

/// A bf16 pixel agent with plain settings for the precision tests: no augmentation, no weight
/// decay, the default heads (the action joins at the critic's input).
fn bf16_pixel_agent(seed: u64) -> (AgentConfig, Agent) {
    let mut c = small_pixel_cfg();
    c.precision = Precision::Bf16;
    c.augment = false;
    c.critic_weight_decay = 0.0;
    assert_eq!(c.critic_action_layer, 0);
    let agent = Agent::new(&c, px(9, 16, 16), 2, Device::Cpu, seed).unwrap();
    assert_eq!(agent.compute_kind(), Kind::BFloat16);
    (c, agent)
}

/// Adds `by` to every entry of the online critic parameter `name` (in place, shared storage).
fn shift_critic_param(agent: &Agent, name: &str, by: f64) {
    let mut p = params_of(agent, "critic", false)(name);
    let _ = p.g_add_scalar_(by);
}

/// Under bf16 the critic head computes in fp32: given the same features, its Q near 64 equals
/// an fp32 evaluation of the same head on the same inputs to 1e-5 relative. bf16's step at 64
/// is 0.5, so a head computed in bf16 is off by up to about 4e-3 relative.
#[test]
fn bf16_critic_head_computes_in_fp32() {
    threads();
    let (c, agent) = bf16_pixel_agent(4);
    shift_critic_param(&agent, "q1.out.bias", 64.0);
    let obs = agent.obs_spec();
    let n = 16;
    let mut rng = AgentRng::new(11);
    let b = random_batch(&mut rng, obs, 2, n);
    let feats = agent.features(b.obs.view()).unwrap();
    assert_eq!(feats.len(), n * c.trunk_dim);
    let got = agent.q_of_features(&feats, &b.action, n).unwrap();

    let q = params_of(&agent, "critic", false);
    let f = Tensor::from_slice(&feats).view([n as i64, c.trunk_dim as i64]);
    let a = Tensor::from_slice(&b.action).view([n as i64, 2]);
    let h = Tensor::cat(&[f, a], 1);
    let h = critic_hidden(&q, "q1.", &h, 0, c.critic_layer_norm);
    let h = critic_hidden(&q, "q1.", &h, 1, c.critic_layer_norm);
    let want_t = dense(&h, &q("q1.out.weight"), &q("q1.out.bias")).view([-1]);
    let want: Vec<f32> = Vec::try_from(&want_t).unwrap();
    let rounded: Vec<f32> =
        Vec::try_from(want_t.to_kind(Kind::BFloat16).to_kind(Kind::Float)).unwrap();
    let mut bf16_apart = 0f32;
    for i in 0..n {
        assert!((want[i] - 64.0).abs() < 8.0, "Q {} is not near 64", want[i]);
        let rel = (got[i] - want[i]).abs() / want[i].abs();
        assert!(
            rel <= 1e-5,
            "sample {i}: Q {} vs fp32 {} ({rel:e})",
            got[i],
            want[i]
        );
        bf16_apart = bf16_apart.max((rounded[i] - want[i]).abs() / want[i].abs());
    }
    assert!(
        bf16_apart > 1e-4,
        "bf16 rounding of these Q values is only {bf16_apart:e}: test too weak"
    );
}

/// A TD error of 0.05 at Q near 64 moves the critic's output bias the right way under bf16.
/// Q is set to 64.2, between bf16's 64.0 and 64.5, and the target to 64.15: rounded to bf16 the
/// prediction (64.0) would sit under the target and the bias would rise; in fp32 it falls.
#[test]
fn bf16_small_td_error_at_large_q_moves_the_output_bias() {
    threads();
    let (c, mut agent) = bf16_pixel_agent(6);
    let obs = agent.obs_spec();
    let mut rng = AgentRng::new(12);
    let mut b = random_batch(&mut rng, obs, 2, 1);
    let q0 = agent.q_values(b.obs.view(), &b.action).unwrap()[0];
    shift_critic_param(&agent, "q1.out.bias", 64.2 - q0 as f64);
    let q = agent.q_values(b.obs.view(), &b.action).unwrap()[0];
    assert!((q - 64.2).abs() < 1e-3, "Q {q}");
    b.discount = vec![0.0];
    b.reward = vec![(q - 0.05) / c.reward_scale as f32];
    let y = agent.td_target(&b, 0).unwrap()[0];
    assert!(
        (q - y - 0.05).abs() < 1e-4,
        "TD error {} (Q {q}, target {y})",
        q - y
    );
    let bias = |agent: &Agent| {
        let t = params_of(agent, "critic", false)("q1.out.bias");
        Vec::<f32>::try_from(t.view([-1])).unwrap()[0]
    };
    let before = bias(&agent);
    agent
        .update_parts(&b, 0, parts(true, false, false), false)
        .unwrap();
    let after = bias(&agent);
    assert!(
        after < before - 0.1 * c.critic_lr as f32,
        "the output bias went from {before} to {after}; the TD error says down"
    );
}

/// The TD target through the replay and the agent, with the default's target smoothing on:
/// n-step 3, an episode cut by the time limit (bootstrap with gamma^k), and a terminal (no
/// bootstrap), against a hand computation that uses the smoothing noise the agent drew.
#[test]
fn td_target_through_replay_with_smoothing_by_hand() {
    use ddpg_pixels::replay::{ReplayBuffer, ReplayConfig};
    threads();
    let mut c = AgentConfig::preset(Preset::Default, false);
    c.hidden = vec![8, 6];
    c.trunk_dim = 5;
    c.precision = Precision::Fp32;
    assert!(c.twin_critics && c.target_noise > 0.0 && c.target_noise_follows_schedule);
    assert!(c.state_trunk && c.critic_layer_norm);
    assert_eq!(c.n_step, 3);
    let obs = ObsSpec::State { dim: 3 };
    let mut agent = Agent::new(&c, obs, 2, Device::Cpu, 5).unwrap();
    let mut rng = AgentRng::new(9);
    for _ in 0..3 {
        agent.update(&random_batch(&mut rng, obs, 2, 4), 0).unwrap();
    }
    let rcfg = ReplayConfig {
        capacity: 64,
        obs: ObsSpec::State { dim: 3 },
        frame_stack: 1,
        action_dim: 2,
        n_step: c.n_step,
        gamma: c.gamma as f32,
    };
    let mut replay = ReplayBuffer::new(rcfg.clone()).unwrap();
    let s = |k: usize| [0.1 * k as f32, -0.2 * k as f32, 0.05 * (k * k) as f32];
    let a = |k: usize| [0.3 - 0.1 * k as f32, 0.2 * k as f32 - 0.5];
    // Episode A (ids 0-4): four steps, cut by the time limit (discount 1, last).
    replay.start_episode(ObsRef::State(&s(0))).unwrap();
    let ra = [1.0f32, 2.0, 3.0, 4.0];
    for k in 1..=4 {
        replay
            .push(&a(k), ra[k - 1], 1.0, ObsRef::State(&s(k)), k == 4)
            .unwrap();
    }
    // Episode B (ids 5-7): two steps, the second a true terminal (discount 0).
    replay.start_episode(ObsRef::State(&s(10))).unwrap();
    replay
        .push(&a(11), 5.0, 1.0, ObsRef::State(&s(11)), false)
        .unwrap();
    replay
        .push(&a(12), 6.0, 0.0, ObsRef::State(&s(12)), true)
        .unwrap();
    let ids = [0u64, 2, 5, 6];
    let mut batch = Batch::new(&rcfg, ids.len());
    replay.sample_ids(&ids, &mut batch).unwrap();
    let g = c.gamma as f32;
    // (reward sum, bootstrap multiplier, next state) of each id, by hand.
    let want = [
        (1.0 + g * 2.0 + g * g * 3.0, g * g * g, s(3)), // full 3-step window
        (3.0 + g * 4.0, g * g, s(4)),                   // cut by the time limit after 2
        (5.0 + g * 6.0, 0.0, s(12)),                    // reaches the terminal: no bootstrap
        (6.0, 0.0, s(12)),
    ];
    for (i, (r, d, _)) in want.iter().enumerate() {
        assert!(
            (batch.reward[i] - r).abs() < 1e-5,
            "row {i}: reward {}",
            batch.reward[i]
        );
        assert!(
            (batch.discount[i] - d).abs() < 1e-6,
            "row {i}: discount {}",
            batch.discount[i]
        );
    }

    let step = 20_000;
    let (y, noise) = agent.td_target_with_noise(&batch, step).unwrap();
    assert_eq!(noise.len(), ids.len() * 2);
    let sd = agent.exploration_std(step) as f32;
    let clip = c.target_noise_clip as f32;
    assert!(noise.iter().all(|e| e.abs() <= clip + 1e-7));
    assert!(
        noise.iter().any(|e| e.abs() > 1e-3 && e.abs() < clip),
        "{noise:?} (std {sd})"
    );

    let pa = params_of(&agent, "actor", true);
    let pq = params_of(&agent, "critic", true);
    let next: Vec<f32> = want.iter().flat_map(|w| w.2).collect();
    let s2 = Tensor::from_slice(&next).view([4, 3]);
    // The target trunk's features of the next states.
    let f2 = Tensor::from_slice(&trunk_by_hand(&params_of(&agent, "encoder", true), &s2));
    let f2 = f2.view([4, 5]);
    let h = dense(&f2, &pa("fc0.weight"), &pa("fc0.bias")).relu();
    let h = dense(&h, &pa("fc1.weight"), &pa("fc1.bias")).relu();
    let mu = dense(&h, &pa("out.weight"), &pa("out.bias")).tanh();
    let mu = (mu + Tensor::from_slice(&noise).view([4, 2])).clamp(-1.0, 1.0);
    let head = |p: &str| {
        let h = critic_hidden(&pq, p, &f2, 0, true);
        let h = Tensor::cat(&[&h, &mu], 1); // the state critic's action joins after layer 0
        let h = critic_hidden(&pq, p, &h, 1, true);
        dense(
            &h,
            &pq(&format!("{p}out.weight")),
            &pq(&format!("{p}out.bias")),
        )
    };
    let qmin: Vec<f32> = Vec::try_from(head("q1.").minimum(&head("q2.")).view([-1])).unwrap();
    for i in 0..4 {
        let by_hand = c.reward_scale as f32 * want[i].0 + want[i].1 * qmin[i];
        assert!(
            (y[i] - by_hand).abs() < 1e-5,
            "row {i}: {} vs {by_hand} by hand",
            y[i]
        );
    }
    assert!(qmin[0].abs() > 1e-4, "bootstrap term too small to test");
    // The terminal rows are the scaled reward exactly.
    assert_eq!(y[3], c.reward_scale as f32 * 6.0);
}

/// Two fp32 pixel agents from seed `seed` without target smoothing, with shift padding `pad`:
/// one shifted copy of each observation, and two (`augment_k = augment_m = 2`).
fn drq_pair(pad: usize, seed: u64) -> ((AgentConfig, Agent), (AgentConfig, Agent)) {
    let mut one = small_pixel_cfg();
    one.precision = Precision::Fp32;
    one.target_noise = 0.0;
    one.augment_pad = pad;
    let mut two = one.clone();
    two.augment_k = 2;
    two.augment_m = 2;
    let a1 = Agent::new(&one, px(9, 16, 16), 2, Device::Cpu, seed).unwrap();
    let a2 = Agent::new(&two, px(9, 16, 16), 2, Device::Cpu, seed).unwrap();
    ((one, a1), (two, a2))
}

/// DrQ's K: with two shifted copies of each next observation, the TD target is the mean of the
/// targets of one copy each. An agent with one copy, drawing from the same seed, makes the same
/// copies in two calls (the draws go copy by copy: observations, then next observations).
#[test]
fn drq_k_target_is_the_mean_over_shifted_copies() {
    threads();
    let obs = px(9, 16, 16);
    let ((_, mut a1), (two, mut a2)) = drq_pair(4, 5);
    let batch = random_batch(&mut AgentRng::new(3), obs, 2, 8);
    let t1 = a1.td_target(&batch, 0).unwrap();
    let t2 = a1.td_target(&batch, 0).unwrap();
    let t = a2.td_target(&batch, 0).unwrap();
    assert_eq!(t.len(), 8);
    let mut apart = 0.0f32;
    for i in 0..8 {
        let want = (t1[i] + t2[i]) / 2.0;
        assert!(
            (t[i] - want).abs() <= 1e-5 * want.abs().max(1.0),
            "sample {i}: {} against the mean of {} and {}",
            t[i],
            t1[i],
            t2[i]
        );
        apart = apart.max((t1[i] - t2[i]).abs());
    }
    assert!(apart > 1e-4, "the two shifted copies gave the same targets");

    // With smoothing, each copy draws its own noise: K * n * action_dim values.
    let mut smooth = two.clone();
    smooth.target_noise = 0.2;
    let mut a3 = Agent::new(&smooth, obs, 2, Device::Cpu, 5).unwrap();
    let (_, noise) = a3.td_target_with_noise(&batch, 0).unwrap();
    assert_eq!(noise.len(), 2 * 8 * 2);
}

/// DrQ's M: the critic loss is the mean over M shifted copies against the same target. Without
/// a shift (pad 0) the copies are the same images, so K = M = 2 must update exactly as one copy
/// does (up to float summation order); with a shift, it must not.
#[test]
fn drq_m_copies_average_the_critic_loss() {
    threads();
    let obs = px(9, 16, 16);
    let ((_, mut a1), (_, mut a2)) = drq_pair(0, 9);
    let mut rng = AgentRng::new(4);
    for i in 0..5 {
        let batch = random_batch(&mut rng, obs, 2, 8);
        let (s1, s2) = (a1.update(&batch, i).unwrap(), a2.update(&batch, i).unwrap());
        for (what, x, y) in [
            ("critic loss", s1.critic_loss, s2.critic_loss),
            ("actor loss", s1.actor_loss, s2.actor_loss),
            ("mean Q", s1.q_mean, s2.q_mean),
        ] {
            let (x, y) = (x.unwrap(), y.unwrap());
            assert!(
                (x - y).abs() <= 1e-4 * x.abs().max(1.0),
                "update {i}, {what}: {x} with one copy, {y} with two"
            );
        }
    }
    let weights = |a: &Agent, g: usize| a.groups()[g].1.online.data.copy();
    for g in 0..a1.groups().len() {
        let d = (weights(&a1, g) - weights(&a2, g))
            .abs()
            .max()
            .double_value(&[]);
        assert!(d < 1e-4, "group {g}: weights apart by {d}");
    }

    // Shifted copies: another loss.
    let ((_, mut b1), (_, mut b2)) = drq_pair(4, 9);
    let batch = random_batch(&mut AgentRng::new(4), obs, 2, 8);
    let (x, y) = (
        b1.update(&batch, 0).unwrap().critic_loss.unwrap(),
        b2.update(&batch, 0).unwrap().critic_loss.unwrap(),
    );
    assert!(
        (x - y).abs() > 1e-6,
        "two shifted copies gave one copy's loss {x}"
    );
}

#[test]
fn drq_copies_need_augmentation() {
    let mut c = AgentConfig::preset(Preset::Default, false);
    c.augment_k = 2;
    let e = Agent::new(&c, ObsSpec::State { dim: 3 }, 1, Device::Cpu, 0)
        .err()
        .expect("augment_k = 2 without augment");
    assert!(
        matches!(&e, AgentError::Config(m) if m.contains("need augment = true")),
        "{e}"
    );
    let mut c = small_pixel_cfg();
    c.augment_m = 0;
    assert!(matches!(
        Agent::new(&c, px(9, 16, 16), 1, Device::Cpu, 0),
        Err(AgentError::Config(_))
    ));
}

fn env_info(task: &str, action_repeat: usize) -> policy_file::EnvInfo {
    policy_file::EnvInfo {
        task: task.into(),
        action_repeat,
        frame_stack: 3,
        image_size: 24,
        camera: "fixed".into(),
        render_every_repeat: false,
        action_low: vec![-1.0],
        action_high: vec![1.0],
        look: Some(ddpg_pixels::render::RenderLook::Cheap),
    }
}

/// A saved description and one rebuilt from other settings differ exactly where acting
/// differs: env settings, preprocessing and layer shapes are reported by key, while training
/// hyperparameters, wording and keys an older file lacks are not.
#[test]
fn description_differences_name_what_changes_how_the_policy_acts() {
    threads();
    let obs = px(9, 24, 24);
    let cfg = small_pixel_cfg();
    let a = Agent::new(&cfg, obs, 1, Device::Cpu, 1).unwrap();
    let info = env_info("cartpole_swingup", 8);
    let saved = policy_file::describe(&a, Some(&info));
    assert!(policy_file::description_differences(&saved, &saved).is_empty());

    // Training hyperparameters only: nothing that acting reads.
    let mut lr = cfg.clone();
    lr.actor_lr *= 3.0;
    lr.critic_layer_norm = !lr.critic_layer_norm;
    let b = Agent::new(&lr, obs, 1, Device::Cpu, 2).unwrap();
    let built = policy_file::describe(&b, Some(&info));
    assert!(policy_file::description_differences(&saved, &built).is_empty());

    // Env settings, one by one, by key with both values.
    let mut other = info.clone();
    other.action_repeat = 4;
    other.task = "cartpole_balance".into();
    other.look = Some(ddpg_pixels::render::RenderLook::Dmc);
    let built = policy_file::describe(&a, Some(&other));
    let d = policy_file::description_differences(&saved, &built);
    let keys: Vec<&str> = d.iter().map(|(k, _, _)| k.as_str()).collect();
    assert_eq!(keys, ["env.action_repeat", "env.look", "env.task"], "{d:?}");
    assert_eq!(d[0].1, "8");
    assert_eq!(d[0].2, "4");
    assert_eq!(d[2].1, "\"cartpole_swingup\"");

    // The preprocessing and a layer's width.
    let mut pre = cfg.clone();
    pre.pixel_range = ddpg_pixels::agent::PixelRange::ZeroOne;
    pre.hidden = vec![32, 48];
    let c = Agent::new(&pre, obs, 1, Device::Cpu, 3).unwrap();
    let d = policy_file::description_differences(&saved, &policy_file::describe(&c, Some(&info)));
    let keys: Vec<&str> = d.iter().map(|(k, _, _)| k.as_str()).collect();
    assert!(keys.contains(&"preprocessing.pixel_range"), "{d:?}");
    assert!(keys.contains(&"architecture.actor.hidden[1].out"), "{d:?}");
    assert!(keys.contains(&"architecture.actor.output.in"), "{d:?}");
    assert!(!keys.iter().any(|k| k.ends_with("formula")), "{d:?}");

    // An older file's description: a key it lacks is not compared; one the rebuilt side
    // lacks is.
    let mut older = saved.clone();
    older["env"].as_object_mut().unwrap().remove("look");
    older["observation"]["layout"] = serde_json::json!("older wording");
    let built = policy_file::describe(&a, Some(&other));
    let d = policy_file::description_differences(&older, &built);
    let keys: Vec<&str> = d.iter().map(|(k, _, _)| k.as_str()).collect();
    assert_eq!(keys, ["env.action_repeat", "env.task"], "{d:?}");
    let d = policy_file::description_differences(&saved, &policy_file::describe(&a, None));
    assert_eq!(d.len(), 1, "{d:?}");
    assert_eq!((d[0].0.as_str(), d[0].2.as_str()), ("env", "null"));
    // A file saved without env settings records none to compare.
    let no_env = policy_file::describe(&a, None);
    assert!(policy_file::description_differences(&no_env, &built).is_empty());
}

/// A run whose settings leave the look to the machine keeps the look its policy was trained
/// in; a look the settings name, a state run, and a description without a look change
/// nothing.
#[test]
fn the_trained_look_is_kept_where_the_settings_say_auto() {
    use ddpg_pixels::env::{EnvConfig, ObsMode};
    use ddpg_pixels::render::RenderLook as Q;
    use ddpg_pixels::train::playback::keep_trained_look;
    let desc = |look: Option<&str>| {
        let mut env = serde_json::json!({"task": "cartpole_swingup"});
        if let Some(l) = look {
            env["look"] = serde_json::json!(l);
        }
        serde_json::json!({ "env": env })
    };
    let pixels = |look| EnvConfig {
        obs: ObsMode::Pixels,
        look,
        ..Default::default()
    };
    for (saved, want) in [("dmc", Q::Dmc), ("cheap", Q::Cheap)] {
        let mut e = pixels(Q::Auto);
        keep_trained_look(&mut e, Some(&desc(Some(saved))));
        assert_eq!(e.look, want);
    }
    let mut e = pixels(Q::Cheap);
    keep_trained_look(&mut e, Some(&desc(Some("dmc"))));
    assert_eq!(e.look, Q::Cheap, "a look the settings name stays");
    for d in [Some(desc(None)), Some(desc(Some("bogus"))), None] {
        let mut e = pixels(Q::Auto);
        keep_trained_look(&mut e, d.as_ref());
        assert_eq!(e.look, Q::Auto, "{d:?}");
    }
    let mut e = EnvConfig {
        obs: ObsMode::State,
        ..Default::default()
    };
    keep_trained_look(&mut e, Some(&desc(Some("dmc"))));
    assert_eq!(e.look, Q::Auto, "state runs render nothing");
}
