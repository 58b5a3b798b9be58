//! Every value of a scene checked against its documented range (docs/scene-format.md),
//! and the keys that belong to another source kind refused.

use super::*;

/// The most samples one period of a generated light waveform may have: 8 Mi, ten times
/// the default lamps' (0.8 M for LiFiMAX, 1 M for OpenVLC).
pub const MAX_PERIOD_SAMPLES: usize = 1 << 23;

/// The most pixels a camera may have (the board has 640 x 240).
pub const MAX_PIXELS: usize = 1 << 22;

/// The most sub-rays a frame may trace: 640 x 240 at subpixels = 8 is 9.8 M.
pub const MAX_RAYS: usize = 1 << 26;

impl SceneConfig {
    /// Length: one flat list of checks, one per key of the scene file, in the file's order,
    /// each naming the key and its range.
    pub(super) fn validate(&self, c: &Checker) -> Result<(), SceneError> {
        let s = &self.source;
        let only = |key: &str, present: bool, kind: &str| -> Result<(), SceneError> {
            if present {
                Err(c.fail(
                    "source",
                    0,
                    key,
                    "given".into(),
                    &format!("allowed only with kind = \"{kind}\""),
                ))
            } else {
                Ok(())
            }
        };
        if s.kind != SourceKind::Openvlc {
            only("bit_rate_hz", s.bit_rate_hz.is_some(), "openvlc")?;
            only("samples_per_bit", s.samples_per_bit.is_some(), "openvlc")?;
            only("bits", s.bits.is_some(), "openvlc")?;
        }
        if s.kind != SourceKind::Lifimax {
            only("symbol_rate_hz", s.symbol_rate_hz.is_some(), "lifimax")?;
            only("carrier_hz", s.carrier_hz.is_some(), "lifimax")?;
            only("rolloff", s.rolloff.is_some(), "lifimax")?;
            only("qam_order", s.qam_order.is_some(), "lifimax")?;
            only(
                "samples_per_symbol",
                s.samples_per_symbol.is_some(),
                "lifimax",
            )?;
            only("symbols", s.symbols.is_some(), "lifimax")?;
            only("modulation_index", s.modulation_index.is_some(), "lifimax")?;
        }
        if s.kind == SourceKind::Csv && s.path.is_none() {
            return Err(c.fail(
                "source",
                0,
                "path",
                "missing".into(),
                "required with kind = \"csv\"",
            ));
        }
        if s.kind != SourceKind::Csv {
            only("path", s.path.is_some(), "csv")?;
        }
        if let Some(t) = s.led_tau_s {
            c.range(("source", 0, "led_tau_s"), t, 0.0, 1.0, true)?;
        }
        if let Some(v) = s.bit_rate_hz {
            c.range(("source", 0, "bit_rate_hz"), v, 1.0, 1e10, false)?;
        }
        if let Some(v) = s.samples_per_bit {
            if !(2..=100_000).contains(&v) || v % 2 != 0 {
                return Err(c.fail(
                    "source",
                    0,
                    "samples_per_bit",
                    v.to_string(),
                    "allowed: an even integer in [2, 100000]",
                ));
            }
        }
        if let Some(v) = s.bits {
            c.int_range(("source", 0, "bits"), v, 8, 1_000_000)?;
        }
        if let Some(v) = s.symbol_rate_hz {
            c.range(("source", 0, "symbol_rate_hz"), v, 1.0, 1e10, false)?;
        }
        if let Some(v) = s.carrier_hz {
            c.range(("source", 0, "carrier_hz"), v, 0.0, 1e11, false)?;
        }
        if let Some(v) = s.rolloff {
            c.range(("source", 0, "rolloff"), v, 0.0, 1.0, false)?;
        }
        if let Some(v) = s.modulation_index {
            c.range(("source", 0, "modulation_index"), v, 0.0, 10.0, false)?;
        }
        if let Some(q) = s.qam_order {
            if ![4, 16, 64, 256].contains(&q) {
                return Err(c.fail(
                    "source",
                    0,
                    "qam_order",
                    q.to_string(),
                    "allowed: 4, 16, 64 or 256",
                ));
            }
        }
        if let Some(v) = s.samples_per_symbol {
            c.int_range(("source", 0, "samples_per_symbol"), v, 4, 100_000)?;
        }
        if let Some(v) = s.symbols {
            c.int_range(("source", 0, "symbols"), v, 16, 1_000_000)?;
        }
        // One period of light is held as samples, and the correlation's FFTs need a few
        // times as many complex values: each key may be in range and their product not.
        let (per, count, keys) = match s.kind {
            SourceKind::Openvlc => {
                let d = crate::openvlc::OpenVlc::default();
                let per = s.samples_per_bit.unwrap_or(d.samples_per_bit);
                (per, s.bits.unwrap_or(d.bits), ("samples_per_bit", "bits"))
            }
            SourceKind::Lifimax => {
                let d = crate::lifimax::LiFiMax::default();
                let per = s.samples_per_symbol.unwrap_or(d.samples_per_symbol);
                (
                    per,
                    s.symbols.unwrap_or(d.symbols),
                    ("samples_per_symbol", "symbols"),
                )
            }
            SourceKind::Csv => (0, 0, ("", "")),
        };
        if per.saturating_mul(count) > MAX_PERIOD_SAMPLES {
            let key = if s.symbols.is_some() || s.bits.is_some() {
                keys.1
            } else {
                keys.0
            };
            return Err(c.fail(
                "source",
                0,
                key,
                format!(
                    "{} x {} = {} samples per period",
                    keys.0,
                    keys.1,
                    per * count
                ),
                &format!(
                    "allowed: {} x {} at most {MAX_PERIOD_SAMPLES} (about 1 GB of working memory)",
                    keys.0, keys.1
                ),
            ));
        }

        let e = &self.emitter;
        c.finite_vec("emitter", 0, "position_m", e.position_m)?;
        c.range(
            ("emitter", 0, "transmit_power_w"),
            e.transmit_power_w,
            0.0,
            1e4,
            false,
        )?;
        c.range(
            ("emitter", 0, "divergence_rad"),
            e.divergence_rad,
            0.0,
            std::f64::consts::PI,
            true,
        )?;
        c.range(("emitter", 0, "system_loss"), e.system_loss, 0.0, 1.0, true)?;
        let aim = e.aim_m.unwrap_or(self.camera.look_at_m);
        c.direction("emitter", 0, "aim_m", aim - e.position_m)?;

        let r = &self.reference;
        if let Some(p) = r.position_m {
            c.finite_vec("reference", 0, "position_m", p)?;
        }
        c.range(("reference", 0, "aperture_m"), r.aperture_m, 0.0, 1.0, true)?;
        c.range(
            ("reference", 0, "responsivity_a_per_w"),
            r.responsivity_a_per_w,
            0.0,
            10.0,
            true,
        )?;
        c.range(
            ("reference", 0, "gain_v_per_a"),
            r.gain_v_per_a,
            0.0,
            1e12,
            true,
        )?;
        let (lo, hi) = crate::threshold::THRESHOLD_RANGE_V;
        c.range(
            ("reference", 0, "threshold_v"),
            r.threshold_v,
            lo,
            hi,
            false,
        )?;
        c.range(
            ("reference", 0, "amplitude_v"),
            r.amplitude_v,
            0.0,
            10.0,
            true,
        )?;
        c.range(("reference", 0, "jitter_s"), r.jitter_s, 0.0, 1e-6, false)?;
        c.range(("reference", 0, "noise_v"), r.noise_v, 0.0, 10.0, false)?;

        let k = &self.camera;
        c.finite_vec("camera", 0, "position_m", k.position_m)?;
        c.finite_vec("camera", 0, "look_at_m", k.look_at_m)?;
        c.direction("camera", 0, "look_at_m", k.look_at_m - k.position_m)?;
        c.direction("camera", 0, "up", k.up)?;
        if Camera::axes_looking_at(k.position_m, k.look_at_m, k.up).is_none() {
            return Err(c.fail(
                "camera",
                0,
                "up",
                format!("{:?}", k.up),
                "allowed: a direction not parallel to the view direction",
            ));
        }
        for (key, v) in [("width", k.width), ("height", k.height)] {
            c.int_range(("camera", 0, key), v, 1, 8192)?;
        }
        c.int_range(("camera", 0, "subpixels"), k.subpixels, 1, 8)?;
        // Every pixel holds its truth and echoes, and every sub-ray is traced.
        let pixels = k.width * k.height;
        if pixels > MAX_PIXELS {
            return Err(c.fail(
                "camera",
                0,
                "height",
                format!("width x height = {pixels} pixels"),
                &format!("allowed: at most {MAX_PIXELS} pixels (2048 x 2048)"),
            ));
        }
        let rays = pixels * k.subpixels * k.subpixels;
        if rays > MAX_RAYS {
            return Err(c.fail(
                "camera",
                0,
                "subpixels",
                format!("{} ({rays} sub-rays)", k.subpixels),
                &format!("allowed: width x height x subpixels^2 at most {MAX_RAYS} sub-rays"),
            ));
        }
        c.range(
            ("camera", 0, "focal_length_m"),
            k.focal_length_m,
            0.0,
            10.0,
            true,
        )?;
        c.range(
            ("camera", 0, "pixel_pitch_m"),
            k.pixel_pitch_m[0],
            0.0,
            1e-3,
            true,
        )?;
        c.range(
            ("camera", 0, "pixel_pitch_m"),
            k.pixel_pitch_m[1],
            0.0,
            1e-3,
            true,
        )?;
        if let Some([cx, cy]) = k.principal_point_px {
            c.range(("camera", 0, "principal_point_px"), cx, -1e5, 1e5, false)?;
            c.range(("camera", 0, "principal_point_px"), cy, -1e5, 1e5, false)?;
        }
        c.range(("camera", 0, "aperture_m"), k.aperture_m, 0.0, 10.0, true)?;

        let n = &self.sensor;
        c.range(("sensor", 0, "exposure_s"), n.exposure_s, 0.0, 10.0, true)?;
        c.range(
            ("sensor", 0, "quantum_efficiency"),
            n.quantum_efficiency,
            0.0,
            1.0,
            true,
        )?;
        if let Some(w) = n.wavelength_m {
            c.range(("sensor", 0, "wavelength_m"), w, 100e-9, 20e-6, false)?;
        }
        c.range(
            ("sensor", 0, "electrons_per_dn"),
            n.electrons_per_dn,
            0.0,
            1e6,
            true,
        )?;
        c.int_range(("sensor", 0, "adc_bits"), n.adc_bits, 1, 16)?;
        let full = ((1u64 << n.adc_bits) - 1) as f64;
        c.range(
            ("sensor", 0, "black_level_dn"),
            n.black_level_dn,
            0.0,
            full,
            false,
        )?;
        c.range(
            ("sensor", 0, "read_noise_e"),
            n.read_noise_e,
            0.0,
            1e6,
            false,
        )?;

        c.range(
            ("scene", 0, "depth_offset_m"),
            self.scene.depth_offset_m,
            -1e4,
            1e4,
            false,
        )?;
        c.range(
            ("scene", 0, "ambient_w_per_m2"),
            self.scene.ambient_w_per_m2,
            0.0,
            1e4,
            false,
        )?;

        for (i, o) in self.object.iter().enumerate() {
            if let Some(v) = o.velocity() {
                c.finite_vec("object", i, "velocity_m_per_s", v)?;
                if v.norm() > 100.0 {
                    return Err(c.fail(
                        "object",
                        i,
                        "velocity_m_per_s",
                        format!("{v:?}"),
                        "allowed: at most 100 m/s",
                    ));
                }
            }
            match o {
                ObjectConfig::Plane {
                    point_m,
                    normal,
                    reflectivity,
                    ..
                } => {
                    c.finite_vec("object", i, "point_m", *point_m)?;
                    c.direction("object", i, "normal", *normal)?;
                    c.range(
                        ("object", i, "reflectivity"),
                        *reflectivity,
                        0.0,
                        1.0,
                        false,
                    )?;
                }
                ObjectConfig::Box {
                    min_m,
                    max_m,
                    reflectivity,
                    ..
                } => {
                    c.finite_vec("object", i, "min_m", *min_m)?;
                    c.finite_vec("object", i, "max_m", *max_m)?;
                    if !(min_m.x < max_m.x && min_m.y < max_m.y && min_m.z < max_m.z) {
                        return Err(c.fail(
                            "object",
                            i,
                            "max_m",
                            format!("{max_m:?}"),
                            "allowed: every coordinate above min_m's",
                        ));
                    }
                    c.range(
                        ("object", i, "reflectivity"),
                        *reflectivity,
                        0.0,
                        1.0,
                        false,
                    )?;
                }
                ObjectConfig::Boehler {
                    center_m,
                    normal,
                    up,
                    radius_m,
                    hub_radius_m,
                    spokes,
                    step_m,
                    reflectivity,
                    ..
                } => {
                    c.finite_vec("object", i, "center_m", *center_m)?;
                    c.direction("object", i, "normal", *normal)?;
                    c.direction("object", i, "up", *up)?;
                    let nn = normal.unit().unwrap_or_default();
                    if (*up - nn * up.dot(nn)).unit().is_none() {
                        return Err(c.fail(
                            "object",
                            i,
                            "up",
                            format!("{up:?}"),
                            "allowed: a direction not parallel to the normal",
                        ));
                    }
                    c.range(("object", i, "radius_m"), *radius_m, 0.0, 100.0, true)?;
                    c.range(
                        ("object", i, "hub_radius_m"),
                        *hub_radius_m,
                        0.0,
                        *radius_m,
                        false,
                    )?;
                    c.int_range(("object", i, "spokes"), *spokes, 2, 360)?;
                    c.range(("object", i, "step_m"), *step_m, 0.0, 100.0, true)?;
                    c.range(
                        ("object", i, "reflectivity"),
                        *reflectivity,
                        0.0,
                        1.0,
                        false,
                    )?;
                }
            }
        }
        for (i, m) in self.multipath.iter().enumerate() {
            c.range(
                ("multipath", i, "extra_path_m"),
                m.extra_path_m,
                0.0,
                1e4,
                true,
            )?;
            c.range(
                ("multipath", i, "relative_gain"),
                m.relative_gain,
                0.0,
                10.0,
                false,
            )?;
        }
        Ok(())
    }
}
