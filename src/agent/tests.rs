use super::*;

#[test]
fn parse_device_accepts_cpu_auto_and_rejects_garbage() {
    tch::set_num_threads(1);
    assert_eq!(parse_device("cpu").unwrap(), Device::Cpu);
    assert_eq!(parse_device(" CPU ").unwrap(), Device::Cpu);
    let auto = parse_device("auto").unwrap();
    assert_eq!(auto == Device::Cpu, !tch::Cuda::is_available());
    assert!(matches!(parse_device("tpu"), Err(AgentError::Device(_))));
    assert!(matches!(parse_device("cuda:x"), Err(AgentError::Device(_))));
    if !tch::Cuda::is_available() {
        let e = parse_device("cuda").unwrap_err().to_string();
        assert!(e.contains("cuda:0 requested"), "{e}");
    }
    // Names read without asking the machine (a config for a GPU node, checked elsewhere).
    assert_eq!(device_name(" Auto").unwrap(), DeviceName::Auto);
    assert_eq!(device_name("gpu").unwrap(), DeviceName::Cuda(0));
    assert_eq!(device_name("cuda:7").unwrap(), DeviceName::Cuda(7));
    assert!(device_name("cuda:-1").is_err() && device_name("tpu").is_err());
}

/// Networks too large for the memory are refused by their size, before allocation; an
/// unknown amount of memory is not checked. Off the CPU, the host memory checked is that
/// of the initial values alone.
#[test]
fn networks_larger_than_the_memory_are_refused() {
    let e = check_memory(1_000_000, Device::Cpu, Some(23_999_999))
        .unwrap_err()
        .to_string();
    assert!(e.contains("1000000 parameters, about 0.02 GB"), "{e}");
    check_memory(1_000_000, Device::Cpu, Some(24_000_000)).unwrap();
    check_memory(1_000_000, Device::Cuda(0), Some(8_000_000)).unwrap();
    let e = check_memory(1_000_000, Device::Cuda(0), Some(7_999_999))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("about 0.01 GB of memory to make their initial values in"),
        "{e}"
    );
    check_memory(i64::MAX, Device::Cpu, None).unwrap();
    assert!(check_memory(i64::MAX, Device::Cpu, Some(u64::MAX - 1)).is_err());
    // Through Agent::new, where this machine says how much memory it has and that is less
    // than the 2.9 TB these networks would take.
    let cfg = AgentConfig {
        hidden: vec![200_000, 200_000],
        ..AgentConfig::preset(Preset::Default, false)
    };
    if crate::hw::mem_available().is_some_and(|a| a < 2_000_000_000_000) {
        let obs = ObsSpec::State { dim: 5 };
        let e = Agent::new(&cfg, obs, 1, Device::Cpu, 0)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("more than the") && e.contains("agent.hidden"),
            "{e}"
        );
    }
}

#[test]
fn emulated_bf16_warns_only_for_pixel_bf16_on_a_cpu_without_bf16_units() {
    use config::emulated_bf16_warning as warn;
    let (bf, f) = (Kind::BFloat16, Kind::Float);
    let w = warn(bf, Device::Cpu, true, false).expect("pixel bf16 on a plain CPU");
    assert!(w.contains("avx512_bf16") && w.contains("fp32"), "{w}");
    // Any one condition missing: no warning.
    assert_eq!(warn(bf, Device::Cpu, true, true), None);
    assert_eq!(warn(f, Device::Cpu, true, false), None);
    assert_eq!(warn(bf, Device::Cpu, false, false), None);
    assert_eq!(warn(bf, Device::Cuda(0), true, false), None);
}

#[test]
fn precision_resolves() {
    use crate::hw::{cpu_has_fast_bf16, cuda_compute_capability};
    use config::compute_kind;
    assert_eq!(compute_kind(Precision::Fp32, Device::Cpu), Kind::Float);
    assert_eq!(compute_kind(Precision::Bf16, Device::Cpu), Kind::BFloat16);
    let auto = compute_kind(Precision::Auto, Device::Cpu);
    assert_eq!(auto == Kind::BFloat16, cpu_has_fast_bf16());
    // CUDA: bf16 from compute capability 8.0 (asked of the driver), fp32 before it or
    // where the driver cannot say (no driver here, or no such device).
    let cap = cuda_compute_capability(0);
    if tch::Cuda::is_available() {
        let (major, minor) = cap.expect("libtorch sees a GPU but the driver gave no capability");
        assert!(
            (3..100).contains(&major) && (0..10).contains(&minor),
            "{major}.{minor}"
        );
    }
    assert_eq!(
        compute_kind(Precision::Auto, Device::Cuda(0)) == Kind::BFloat16,
        cap.is_some_and(|(major, _)| major >= 8)
    );
    assert_eq!(cuda_compute_capability(4096), None);
    assert_eq!(
        compute_kind(Precision::Auto, Device::Cuda(4096)),
        Kind::Float
    );
    assert_eq!(
        compute_kind(Precision::Bf16, Device::Cuda(4096)),
        Kind::BFloat16
    );
    let c: AgentConfig = toml::from_str("precision = \"bf16\"").unwrap();
    assert_eq!(c.precision, Precision::Bf16);
    assert!(toml::from_str::<AgentConfig>("precision = \"fp16\"").is_err());
}

#[test]
fn presets_exist_serialise_and_reject_unknown_keys() {
    for preset in Preset::ALL {
        for pixels in [true, false] {
            let c = AgentConfig::preset(preset, pixels);
            c.validate().unwrap();
            let text = toml::to_string(&c).unwrap();
            let back: AgentConfig = toml::from_str(&text).unwrap();
            assert_eq!(back, c);
        }
    }
    assert_eq!("paper".parse::<Preset>(), Ok(Preset::Paper));
    let e = "nope".parse::<Preset>().unwrap_err();
    assert_eq!(e, "unknown preset 'nope'; known presets: default, paper");
    let paper = AgentConfig::preset(Preset::Paper, true);
    assert_eq!(
        (paper.actor_lr, paper.critic_lr, paper.tau),
        (1e-4, 1e-3, 1e-3)
    );
    assert_eq!(
        (paper.batch_size, paper.reward_scale, paper.final_layer_init),
        (16, 0.1, 3e-4)
    );
    let s = AgentConfig::preset(Preset::Paper, false);
    assert_eq!(
        (s.batch_size, s.reward_scale, s.hidden.clone()),
        (64, 1.0, vec![400, 300])
    );
    // The default preset: pixels decay the exploration std at lr 3e-4; state keeps a fixed std
    // of 0.2 at lr 1e-3 after 20k env steps of random actions.
    let dp = AgentConfig::preset(Preset::Default, true);
    assert_eq!(
        (
            dp.actor_lr,
            dp.critic_lr,
            dp.std_start,
            dp.std_end,
            dp.warmup_steps
        ),
        (3e-4, 3e-4, 1.0, 0.1, 1000)
    );
    let ds = AgentConfig::preset(Preset::Default, false);
    assert_eq!(
        (
            ds.actor_lr,
            ds.critic_lr,
            ds.std_start,
            ds.std_end,
            ds.warmup_steps
        ),
        (1e-3, 1e-3, 0.2, 0.2, 20_000)
    );
    assert!(ds.state_trunk && ds.critic_layer_norm && !dp.state_trunk);
    assert!(toml::from_str::<AgentConfig>("tua = 0.1").is_err());
    // Partial tables fill the rest from Default; overrides layer on a preset.
    let partial: AgentConfig = toml::from_str("tau = 0.05").unwrap();
    assert_eq!(partial.tau, 0.05);
    // ...except the pre-tanh penalty, which is off when missing (older run directories).
    assert_eq!(partial.actor_pre_tanh_l2, 0.0);
    assert_eq!(AgentConfig::default().actor_pre_tanh_l2, 1e-3);
    // ...and the critic's LayerNorm, the same way.
    assert!(!partial.critic_layer_norm);
    assert!(AgentConfig::default().critic_layer_norm);
    let o = paper
        .with_overrides(&serde_json::json!({"n_step": 3, "augment": true}))
        .unwrap();
    assert_eq!((o.n_step, o.augment, o.tau), (3, true, 1e-3));
    assert!(
        paper
            .with_overrides(&serde_json::json!({"bogus": 1}))
            .is_err()
    );
    assert!(
        paper
            .with_overrides(&serde_json::json!({"tau": "x"}))
            .is_err()
    );
}
