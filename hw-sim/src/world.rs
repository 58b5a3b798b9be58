//! The simulated world assembled from a scene, and the frames its camera sees.
//!
//! Building a [`World`] does the work that does not depend on the delay once: the light
//! waveform, the binary reference, the exact correlation C, and for every pixel its first
//! hit, bistatic path, echo delay and signal electrons. Rendering a frame for a reference
//! delay s is then a table look-up of C and the pixel noise per pixel (see
//! [`crate::pixel`]). Effects the scene does not enable (extra echoes, ambient light, each
//! noise term) are skipped, not computed as zeros.
//!
//! Per pixel with first hit T on a surface of reflectivity rho and normal n:
//! - total path d = |E - T| + |T - R| + d_o (eq. 21), echo delay tau = d / c;
//! - irradiance from the lamp E_T = P_T 8 / (pi Phi^2 |E - T|^2) A_SL cos(theta_i), inside
//!   the beam cone and not shadowed (eq. 4 as an irradiance, see [`crate::channel`]);
//! - radiance rho E_T / pi (Lambertian), collected by the lens onto the pixel:
//!   P_pix = rho E_T / pi * (pi D^2 / 4) * p_x p_y cos^4(alpha) / f^2.

use crate::camera::Camera;
use crate::channel::LosLink;
use crate::correlation::{Correlation, CorrelationTable};
use crate::pixel::Sensor;
use crate::primitives::{first_hit, Primitive};
use crate::scene::{SceneConfig, SceneError};
use crate::source::Source;
use crate::threshold::{rpd_volts_per_unit, Reference, ThresholdCircuit};
use crate::waveform::Waveform;
use pptof_base::geometry::{Ray, Vec3};
use pptof_base::rng::Rng;
use pptof_base::units::SPEED_OF_LIGHT;

/// Lag step of the correlation table used to render frames, seconds (the delayer's grid).
pub const TABLE_STEP_S: f64 = 10e-12;
/// Largest correlation table a renderer builds; wider lag spans use a coarser step.
const TABLE_MAX_POINTS: usize = 1 << 21;

/// What the camera's pixels see, fixed for a scene.
#[derive(Debug, Clone, PartialEq)]
pub struct PixelMap {
    pub width: usize,
    pub height: usize,
    /// Direct echo delay tau = d / c per pixel, seconds (0 where nothing is hit).
    pub tau_s: Vec<f64>,
    /// Signal electrons of the direct echo over one exposure.
    pub signal_e: Vec<f64>,
    /// Ambient electrons over one exposure; empty when the scene has no ambient light.
    pub ambient_e: Vec<f64>,
    /// Ground-truth total path d incl. d_o, metres (0 where nothing is hit).
    pub truth_path_m: Vec<f64>,
    /// Ground-truth z-depth in the camera frame, metres (0 where nothing is hit).
    pub truth_depth_m: Vec<f64>,
    /// Whether the pixel's ray hits an object.
    pub hit: Vec<bool>,
    /// With sub-rays (`[camera] subpixels` > 1): pixel i's echoes are
    /// `echoes[echo_start[i]..echo_start[i + 1]]`; empty with one ray per pixel.
    pub echo_start: Vec<u32>,
    /// (delay s, signal electrons) of each echo: the lit sub-rays, merged where their
    /// paths lie within [`MERGE_M`].
    pub echoes: Vec<(f64, f64)>,
    /// With sub-rays: whether the pixel has more than one echo (its footprint spans
    /// paths further apart than [`MERGE_M`]: a depth edge). Empty with one ray per pixel.
    pub mixed: Vec<bool>,
}

/// Sub-rays whose paths are this close are one echo, metres (3.3 ps).
pub const MERGE_M: f64 = 1e-3;

/// One ray's first hit, as [`World::trace`] needs it.
struct Cast {
    path_m: f64,
    depth_m: f64,
    signal_e: f64,
    ambient_e: f64,
}

/// How the sweep's samples are made noisy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Noise {
    /// The scene's sensor: shot, read and ADC terms as configured.
    Sensor,
    /// No noise, no quantisation.
    None,
    /// AWGN on A - B at a measurement SNR per pixel: SNR = mean_i s_i^2 / sigma^2 over the M
    /// noiseless samples s_i of that pixel. A pixel without signal stays exactly 0.
    AwgnSnrDb(f64),
}

/// The simulated world of one scene.
#[derive(Debug, Clone)]
pub struct World {
    pub scene: SceneConfig,
    pub source: Source,
    pub light: Waveform,
    pub threshold: ThresholdCircuit,
    pub correlation: Correlation,
    pub camera: Camera,
    pub sensor: Sensor,
    pub objects: Vec<Primitive>,
    pub pixels: PixelMap,
    /// Extra echoes (extra delay s, relative gain), eq. 12 with K > 1.
    pub multipath: Vec<(f64, f64)>,
}

/// A simulated sweep: M frames of A - B and A + B, in DN (see [`crate::pixel`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Sweep {
    pub delays_s: Vec<f64>,
    pub width: usize,
    pub height: usize,
    /// A - B, M x H x W, row-major.
    pub diff: Vec<f32>,
    /// A + B less twice the black level, M x H x W.
    pub sum: Vec<f32>,
}

/// C tabulated over the lags a set of delays needs, ready to render frames.
#[derive(Debug, Clone)]
pub struct Renderer {
    pub table: CorrelationTable,
    pub duty: f64,
    /// The surfaces' delays it was tabulated for, s: a pixel map whose delays leave this
    /// range needs a new renderer ([`Renderer::covers`]).
    pub covers: (f64, f64),
}

impl World {
    /// Build the world a scene describes.
    pub fn new(scene: SceneConfig) -> Result<World, SceneError> {
        let source = Source::from_config(&scene.source, &scene.base_dir);
        let light = source.light()?;
        let e = &scene.emitter;
        let r = &scene.reference;
        let rpd_link = LosLink {
            divergence_rad: e.divergence_rad,
            aperture_m: r.aperture_m,
            system_loss: e.system_loss,
        };
        let rpd_distance = (scene.rpd_position() - e.position_m).norm();
        let received = e.transmit_power_w * rpd_link.eta(rpd_distance);
        let threshold = ThresholdCircuit {
            volts_per_unit: rpd_volts_per_unit(r.gain_v_per_a, r.responsivity_a_per_w, received),
            threshold_v: r.threshold_v,
            amplitude_v: r.amplitude_v,
            noise_v: r.noise_v,
            jitter_s: r.jitter_s,
            seed: scene.source.seed ^ 0x0005_EED0_F7E5,
        };
        let reference = threshold.reference(&light);
        if reference.is_constant() {
            let y = threshold.rpd_volts(&light);
            let lo = y.iter().copied().fold(f64::INFINITY, f64::min);
            let hi = y.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            return Err(scene.invalid(
                "reference",
                0,
                "threshold_v",
                format!("{}", r.threshold_v),
                &format!(
                    "the RPD signal spans [{lo:.3}, {hi:.3}] V at the threshold input, so the reference \
                     would never toggle; allowed: a threshold inside that swing"
                ),
            ));
        }
        let correlation = Correlation::new(&light, &reference);
        let camera = scene.camera();
        let sensor = Sensor::from_config(&scene.sensor, source.wavelength());
        let objects = scene.primitives();
        let multipath = scene
            .multipath
            .iter()
            .map(|m| (m.extra_path_m / SPEED_OF_LIGHT, m.relative_gain))
            .collect();
        let mut world = World {
            pixels: PixelMap {
                width: 0,
                height: 0,
                tau_s: vec![],
                signal_e: vec![],
                ambient_e: vec![],
                truth_path_m: vec![],
                truth_depth_m: vec![],
                hit: vec![],
                echo_start: vec![],
                echoes: vec![],
                mixed: vec![],
            },
            scene,
            source,
            light,
            threshold,
            correlation,
            camera,
            sensor,
            objects,
            multipath,
        };
        world.pixels = world.trace(&world.objects);
        Ok(world)
    }

    /// The binary reference the camera receives.
    pub fn reference(&self) -> &Reference {
        self.correlation.reference()
    }

    /// Cast every pixel's ray: first hit, path, delay and electrons; with `[camera]
    /// subpixels = N` also its N x N sub-rays, whose lit paths become the pixel's echoes.
    fn trace(&self, objects: &[Primitive]) -> PixelMap {
        let (w, h) = (self.camera.width, self.camera.height);
        let n = w * h;
        let sub = self.scene.camera.subpixels.max(1);
        let ambient = self.scene.scene.ambient_w_per_m2;
        let mut map = PixelMap {
            width: w,
            height: h,
            tau_s: vec![0.0; n],
            signal_e: vec![0.0; n],
            ambient_e: if ambient > 0.0 {
                vec![0.0; n]
            } else {
                Vec::new()
            },
            truth_path_m: vec![0.0; n],
            truth_depth_m: vec![0.0; n],
            hit: vec![false; n],
            echo_start: Vec::new(),
            echoes: Vec::new(),
            mixed: Vec::new(),
        };
        if sub > 1 {
            map.echo_start.reserve(n + 1);
            map.echo_start.push(0);
            map.mixed = vec![false; n];
        }
        let mut lit = Vec::with_capacity(sub * sub);
        for row in 0..h {
            for col in 0..w {
                let i = row * w + col;
                // The centre ray: the pixel's truth, and its echo with one ray per pixel.
                let centre = self.cast(objects, col as f64 + 0.5, row as f64 + 0.5, 1.0);
                if let Some(c) = &centre {
                    map.hit[i] = true;
                    map.truth_path_m[i] = c.path_m;
                    map.truth_depth_m[i] = c.depth_m;
                }
                if sub == 1 {
                    if let Some(c) = centre {
                        map.tau_s[i] = c.path_m / SPEED_OF_LIGHT;
                        map.signal_e[i] = c.signal_e;
                        if ambient > 0.0 {
                            map.ambient_e[i] = c.ambient_e;
                        }
                    }
                    continue;
                }
                lit.clear();
                let share = 1.0 / (sub * sub) as f64;
                for a in 0..sub {
                    for b in 0..sub {
                        let u = col as f64 + (b as f64 + 0.5) / sub as f64;
                        let v = row as f64 + (a as f64 + 0.5) / sub as f64;
                        if let Some(c) = self.cast(objects, u, v, share) {
                            if ambient > 0.0 {
                                map.ambient_e[i] += c.ambient_e;
                            }
                            if c.signal_e > 0.0 {
                                lit.push((c.path_m, c.signal_e));
                            }
                        }
                    }
                }
                // Sub-rays whose paths lie within MERGE_M of a group's first are one echo
                // at their signal-weighted mean path: closer than any delay can resolve.
                lit.sort_by(|x, y| x.0.total_cmp(&y.0));
                let first_echo = map.echoes.len();
                let mut k = 0;
                while k < lit.len() {
                    let start = lit[k].0;
                    let (mut e, mut pe) = (0.0, 0.0);
                    while k < lit.len() && lit[k].0 - start <= MERGE_M {
                        e += lit[k].1;
                        pe += lit[k].1 * lit[k].0;
                        k += 1;
                    }
                    map.echoes.push((pe / e / SPEED_OF_LIGHT, e));
                }
                let mine = &map.echoes[first_echo..];
                let total: f64 = mine.iter().map(|x| x.1).sum();
                if total > 0.0 {
                    map.signal_e[i] = total;
                    map.tau_s[i] = mine.iter().map(|x| x.0 * x.1).sum::<f64>() / total;
                }
                map.mixed[i] = mine.len() > 1;
                map.echo_start.push(map.echoes.len() as u32);
            }
        }
        map
    }

    /// The ray through sensor point (u, v) (pixels): its first hit's path (d_o included)
    /// and depth, and the signal and ambient electrons of `share` of a pixel's area.
    fn cast(&self, objects: &[Primitive], u: f64, v: f64, share: f64) -> Option<Cast> {
        let cam = &self.camera;
        let e = &self.scene.emitter;
        let emitter = e.position_m;
        let dir_cam = cam.direction_at(u, v);
        let ray = Ray {
            origin: cam.position,
            dir: cam.to_world(dir_cam),
        };
        let hit = first_hit(objects, &ray)?;
        let t = ray.at(hit.t);
        let to_e = emitter - t;
        let d_et = to_e.norm();
        let mut c = Cast {
            path_m: d_et + hit.t + self.scene.scene.depth_offset_m,
            depth_m: cam.depth_of(t),
            signal_e: 0.0,
            ambient_e: 0.0,
        };
        let lens_area = std::f64::consts::PI * cam.aperture_diameter.powi(2) / 4.0;
        let area = cam.pitch.0 * cam.pitch.1 * share;
        // Power on the pixel per unit of radiance, W per (W m^-2 sr^-1).
        let etendue = lens_area * area * dir_cam.z.powi(4) / cam.focal_length.powi(2);
        let rho_over_pi = hit.reflectivity / std::f64::consts::PI;
        let ambient = self.scene.scene.ambient_w_per_m2;
        if ambient > 0.0 {
            c.ambient_e = self.sensor.electrons(rho_over_pi * ambient * etendue);
        }
        let aim = (self.scene.emitter_aim() - emitter)
            .unit()
            .expect("validated");
        let dir_e = to_e * (1.0 / d_et);
        let cos_i = hit.normal.dot(dir_e);
        let in_beam = (-dir_e).dot(aim) >= (0.5 * e.divergence_rad).cos();
        if cos_i <= 0.0 || !in_beam || self.shadowed(objects, t, dir_e, d_et) {
            return Some(c);
        }
        let illum = LosLink {
            divergence_rad: e.divergence_rad,
            aperture_m: 0.0,
            system_loss: e.system_loss,
        };
        let irradiance = e.transmit_power_w * illum.irradiance_per_watt(d_et) * cos_i;
        c.signal_e = self.sensor.electrons(rho_over_pi * irradiance * etendue);
        Some(c)
    }

    /// Whether anything lies between the surface point `p` and the lamp.
    fn shadowed(
        &self,
        objects: &[Primitive],
        p: Vec3,
        dir_to_emitter: Vec3,
        distance: f64,
    ) -> bool {
        let ray = Ray {
            origin: p + dir_to_emitter * 1e-7,
            dir: dir_to_emitter,
        };
        first_hit(objects, &ray).is_some_and(|h| h.t < distance - 1e-7)
    }

    /// A renderer whose table covers delays in [s_min, s_max] seconds for every pixel.
    pub fn renderer(&self, s_min: f64, s_max: f64) -> Renderer {
        self.renderer_for(&self.pixels, s_min, s_max, 0.0)
    }

    /// [`World::renderer`] for the pixel map `p`, with the delays of its surfaces widened
    /// by `margin_s` either side (so a moving scene's next maps still fall inside).
    pub fn renderer_for(&self, p: &PixelMap, s_min: f64, s_max: f64, margin_s: f64) -> Renderer {
        let (mut t_lo, mut t_hi) = (f64::INFINITY, f64::NEG_INFINITY);
        for (i, &tau) in p.tau_s.iter().enumerate() {
            if p.signal_e[i] > 0.0 {
                t_lo = t_lo.min(tau);
                t_hi = t_hi.max(tau);
            }
        }
        for &(tau, _) in &p.echoes {
            t_lo = t_lo.min(tau);
            t_hi = t_hi.max(tau);
        }
        if t_lo > t_hi {
            (t_lo, t_hi) = (0.0, 0.0);
        }
        let covers = (t_lo - margin_s, t_hi + margin_s);
        let (t_lo, t_hi) = covers;
        let extra = self.multipath.iter().map(|m| m.0).fold(0.0, f64::max);
        let lo = s_min - t_hi - extra;
        let hi = s_max - t_lo;
        let span = (hi - lo).max(0.0);
        let mut h = TABLE_STEP_S;
        while span / h > TABLE_MAX_POINTS as f64 {
            h *= 2.0;
        }
        let n = (span / h).ceil() as usize + 5;
        Renderer {
            table: self.correlation.table(lo - 2.0 * h, h, n),
            duty: self.correlation.duty(),
            covers,
        }
    }

    /// Expected electrons in taps A and B of pixel `i` for reference delay `s`.
    #[inline]
    fn tap_electrons(&self, p: &PixelMap, r: &Renderer, i: usize, s: f64) -> (f64, f64) {
        let e0 = p.signal_e[i];
        let (mut a, mut b) = (0.0, 0.0);
        if !p.echo_start.is_empty() {
            let echoes = &p.echoes[p.echo_start[i] as usize..p.echo_start[i + 1] as usize];
            for &(tau, e) in echoes {
                let c = r.table.eval(s - tau);
                a += 0.5 * e * (1.0 + c);
                b += 0.5 * e * (1.0 - c);
                for &(extra, gain) in &self.multipath {
                    let c = r.table.eval(s - tau - extra);
                    a += 0.5 * e * gain * (1.0 + c);
                    b += 0.5 * e * gain * (1.0 - c);
                }
            }
        } else if e0 > 0.0 {
            let c = r.table.eval(s - p.tau_s[i]);
            a += 0.5 * e0 * (1.0 + c);
            b += 0.5 * e0 * (1.0 - c);
            for &(extra, gain) in &self.multipath {
                let ek = e0 * gain;
                let c = r.table.eval(s - p.tau_s[i] - extra);
                a += 0.5 * ek * (1.0 + c);
                b += 0.5 * ek * (1.0 - c);
            }
        }
        if !p.ambient_e.is_empty() {
            a += p.ambient_e[i] * r.duty;
            b += p.ambient_e[i] * (1.0 - r.duty);
        }
        (a, b)
    }

    /// Taps A and B in DN for one frame at reference delay `s`, with the noise of `sensor`
    /// (whose exposure scales the light against the scene's); `seed` names the frame's
    /// noise. Rows are rendered on the machine's cores; each row
    /// has its own noise stream, so the result does not depend on the thread count.
    pub fn render_taps(
        &self,
        r: &Renderer,
        s: f64,
        sensor: &Sensor,
        seed: u64,
        a: &mut [f64],
        b: &mut [f64],
    ) {
        self.render_taps_from(&self.pixels, r, s, sensor, seed, (a, b))
    }

    /// [`World::render_taps`] of the pixel map `p` (a moving scene's at a frame's time).
    pub fn render_taps_from(
        &self,
        p: &PixelMap,
        r: &Renderer,
        s: f64,
        sensor: &Sensor,
        seed: u64,
        (a, b): (&mut [f64], &mut [f64]),
    ) {
        let w = p.width;
        let base = Rng::new(seed);
        // The pixel map holds the electrons of the scene's exposure: another exposure
        // (the board's register) collects proportionally more or less light.
        let scale = if self.sensor.exposure_s > 0.0 {
            sensor.exposure_s / self.sensor.exposure_s
        } else {
            1.0
        };
        let rows = |first: usize, a: &mut [f64], b: &mut [f64]| {
            for (k, (ra, rb)) in a.chunks_mut(w).zip(b.chunks_mut(w)).enumerate() {
                let row = first + k;
                let mut rng = base.fork(row as u64);
                for col in 0..w {
                    let (ea, eb) = self.tap_electrons(p, r, row * w + col, s);
                    ra[col] = sensor.read_tap(ea * scale, &mut rng);
                    rb[col] = sensor.read_tap(eb * scale, &mut rng);
                }
            }
        };
        let threads = std::thread::available_parallelism()
            .map_or(1, |t| t.get())
            .min(8);
        let rows_per = p.height.div_ceil(threads).max(1);
        std::thread::scope(|sc| {
            for (t, (ca, cb)) in a
                .chunks_mut(rows_per * w)
                .zip(b.chunks_mut(rows_per * w))
                .enumerate()
            {
                let rows = &rows;
                sc.spawn(move || rows(t * rows_per, ca, cb));
            }
        });
    }

    /// Simulate a sweep over `delays_s` (the reference delays actually in effect).
    pub fn sweep(&self, delays_s: &[f64], noise: Noise, seed: u64) -> Sweep {
        self.sweep_averaged(delays_s, noise, seed, 1)
    }

    /// A sweep whose every delay is the mean of `frames` frames (0 counts as 1), each with
    /// its own noise and quantisation, as the daemon averages `frames_per_delay`. AWGN
    /// (`Noise::AwgnSnrDb`) is added once to the mean.
    pub fn sweep_averaged(
        &self,
        delays_s: &[f64],
        noise: Noise,
        seed: u64,
        frames: usize,
    ) -> Sweep {
        self.sweep_averaged_with(delays_s, noise, seed, frames, |_| {})
    }

    /// [`World::sweep_averaged`], calling `done(j)` as each delay `j` is rendered (a long
    /// simulation's progress); the sweep is the same.
    pub fn sweep_averaged_with(
        &self,
        delays_s: &[f64],
        noise: Noise,
        seed: u64,
        frames: usize,
        mut done: impl FnMut(usize),
    ) -> Sweep {
        let frames = frames.max(1);
        let (w, h) = (self.pixels.width, self.pixels.height);
        let n = w * h;
        let m = delays_s.len();
        let s_min = delays_s.iter().copied().fold(f64::INFINITY, f64::min);
        let s_max = delays_s.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let mut out = Sweep {
            delays_s: delays_s.to_vec(),
            width: w,
            height: h,
            diff: vec![0.0; m * n],
            sum: vec![0.0; m * n],
        };
        if m == 0 {
            return out;
        }
        let r = self.renderer(s_min, s_max);
        let sensor = match noise {
            Noise::Sensor => self.sensor.clone(),
            Noise::None | Noise::AwgnSnrDb(_) => Sensor {
                black_level_dn: 0.0,
                ..self.sensor.ideal()
            },
        };
        let black = sensor.black_level_dn;
        let mut a = vec![0.0; n];
        let mut b = vec![0.0; n];
        let mut rng = Rng::new(seed);
        let mut d = vec![0.0f64; n];
        let mut u = vec![0.0f64; n];
        for (j, &s) in delays_s.iter().enumerate() {
            d.fill(0.0);
            u.fill(0.0);
            for _ in 0..frames {
                self.render_taps(&r, s, &sensor, rng.next_u64(), &mut a, &mut b);
                for i in 0..n {
                    d[i] += a[i] - b[i];
                    u[i] += a[i] + b[i] - 2.0 * black;
                }
            }
            let k = frames as f64;
            for (o, v) in out.diff[j * n..(j + 1) * n].iter_mut().zip(&d) {
                *o = (v / k) as f32;
            }
            for (o, v) in out.sum[j * n..(j + 1) * n].iter_mut().zip(&u) {
                *o = (v / k) as f32;
            }
            done(j);
        }
        if let Noise::AwgnSnrDb(snr_db) = noise {
            let snr = 10f64.powf(snr_db / 10.0);
            let base = rng.fork(0xA3C9);
            for i in 0..n {
                let power = (0..m)
                    .map(|j| (out.diff[j * n + i] as f64).powi(2))
                    .sum::<f64>()
                    / m as f64;
                let sigma = (power / snr).sqrt();
                if sigma > 0.0 && sigma.is_finite() {
                    let mut pr = base.fork(i as u64);
                    for j in 0..m {
                        out.diff[j * n + i] += (sigma * pr.normal()) as f32;
                    }
                }
            }
        }
        out
    }
}

mod motion;
