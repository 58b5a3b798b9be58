//! The forward model's speed: one 640x240 frame for one delay (the camera's frame time is
//! 200 ms at 5 fps), and building the world of the Boehler bench.

use criterion::{criterion_group, criterion_main, Criterion};
use hw_sim::scene::SceneConfig;
use hw_sim::world::World;
use std::hint::black_box;
use std::path::Path;

fn world() -> World {
    let scene = SceneConfig::parse(pptof::cli::DEFAULT_SCENE, Path::new("boehler")).unwrap();
    World::new(scene).unwrap()
}

fn frame(c: &mut Criterion) {
    let w = world();
    let renderer = w.renderer(0.0, 50e-9);
    let n = w.pixels.width * w.pixels.height;
    let (mut a, mut b) = (vec![0.0; n], vec![0.0; n]);
    let mut seed = 0;
    c.bench_function(
        "render 640x240 frame, one delay, shot+read+ADC noise",
        |bench| {
            bench.iter(|| {
                seed += 1;
                w.render_taps(&renderer, 25e-9, &w.sensor, seed, &mut a, &mut b);
                black_box(&a);
            })
        },
    );
    let ideal = w.sensor.ideal();
    c.bench_function("render 640x240 frame, one delay, noiseless", |bench| {
        bench.iter(|| {
            w.render_taps(&renderer, 25e-9, &ideal, 0, &mut a, &mut b);
            black_box(&a);
        })
    });
}

fn build(c: &mut Criterion) {
    let mut g = c.benchmark_group("world");
    g.sample_size(10);
    g.bench_function(
        "build Boehler bench (light, reference, 153600 rays)",
        |bench| bench.iter(|| black_box(world())),
    );
    g.bench_function("renderer table for 0..50 ns at 10 ps", |bench| {
        let w = world();
        bench.iter(|| black_box(w.renderer(0.0, 50e-9)))
    });
    g.finish();
}

criterion_group!(benches, frame, build);
criterion_main!(benches);
