use ddpg_pixels::env::*;
use ddpg_pixels::render::*;
fn main() {
    let gl: GlChoice = std::env::args()
        .nth(1)
        .unwrap_or("egl".into())
        .parse()
        .unwrap();
    let q: RenderQuality = std::env::args()
        .nth(2)
        .unwrap_or("cheap".into())
        .parse()
        .unwrap();
    let mut env = Env::new(EnvConfig {
        gl,
        quality: q,
        image_size: 256,
        ..Default::default()
    })
    .unwrap();
    let ts = env.reset(Some(1)).unwrap();
    let px = ts.observation.pixels().unwrap();
    let n = 3 * 256 * 256;
    let hwc = chw_to_hwc(&px[2 * n..], 256, 256);
    image::save_buffer(
        format!("/tmp/snap_{gl:?}_{q:?}.png"),
        &hwc,
        256,
        256,
        image::ExtendedColorType::Rgb8,
    )
    .unwrap();
    let t = std::time::Instant::now();
    for _ in 0..200 {
        env.step(&[0.5]).unwrap();
    }
    println!(
        "{:?} {:?} 256px {:.1} steps/s backend {:?}",
        gl,
        q,
        200.0 / t.elapsed().as_secs_f64(),
        env.backend()
    );
}
