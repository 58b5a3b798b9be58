//! Scene primitives: plane, box and the Boehler star (paper Fig. 13), with ray hits.
//!
//! Every primitive is a Lambertian reflector of reflectivity rho in [0, 1]. A hit returns the
//! distance along the ray and the surface normal facing the ray.

use pptof_base::geometry::{Ray, Vec3};

/// Rays closer than this to their origin do not hit (self-intersection guard), metres.
pub const MIN_HIT_DISTANCE: f64 = 1e-9;

/// Where a ray meets a surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Hit {
    /// Distance along the ray, metres.
    pub t: f64,
    /// Unit normal at the hit, facing the incoming ray.
    pub normal: Vec3,
    /// Lambertian reflectivity rho.
    pub reflectivity: f64,
}

/// An infinite plane through `point` with normal `normal` (both sides reflect).
#[derive(Debug, Clone, PartialEq)]
pub struct Plane {
    pub point: Vec3,
    pub normal: Vec3,
    pub reflectivity: f64,
}

/// An axis-aligned box between corners `min` and `max`.
#[derive(Debug, Clone, PartialEq)]
pub struct BoxShape {
    pub min: Vec3,
    pub max: Vec3,
    pub reflectivity: f64,
}

/// A Boehler star: a 3-D Siemens star. `spokes` raised sectors (each pi/spokes wide,
/// alternating with gaps of the same width) and a central hub lie in the front plane
/// through `center` with outward normal `normal`; a back disc of the same radius lies
/// `step` behind it, seen through the gaps. The side walls of the spokes and of the hub are
/// modelled, so oblique rays are occluded where they would be on the real target. Sector 0
/// starts at the in-plane direction `up`.
#[derive(Debug, Clone, PartialEq)]
pub struct BoehlerStar {
    pub center: Vec3,
    pub normal: Vec3,
    pub up: Vec3,
    pub radius: f64,
    pub hub_radius: f64,
    pub spokes: u32,
    pub step: f64,
    pub reflectivity: f64,
}

/// Any primitive of a scene.
#[derive(Debug, Clone, PartialEq)]
pub enum Primitive {
    Plane(Plane),
    Box(BoxShape),
    Boehler(BoehlerStar),
}

fn facing(normal: Vec3, dir: Vec3) -> Vec3 {
    if normal.dot(dir) > 0.0 {
        -normal
    } else {
        normal
    }
}

/// Distance along `ray` to the plane (point, normal), if ahead of the origin.
fn plane_t(ray: &Ray, point: Vec3, normal: Vec3) -> Option<f64> {
    let den = ray.dir.dot(normal);
    if den == 0.0 {
        return None;
    }
    let t = (point - ray.origin).dot(normal) / den;
    (t > MIN_HIT_DISTANCE && t.is_finite()).then_some(t)
}

impl Plane {
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        let t = plane_t(ray, self.point, self.normal)?;
        Some(Hit {
            t,
            normal: facing(self.normal, ray.dir),
            reflectivity: self.reflectivity,
        })
    }
}

impl BoxShape {
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        let o = [ray.origin.x, ray.origin.y, ray.origin.z];
        let d = [ray.dir.x, ray.dir.y, ray.dir.z];
        let lo = [self.min.x, self.min.y, self.min.z];
        let hi = [self.max.x, self.max.y, self.max.z];
        let (mut t_in, mut t_out) = (f64::NEG_INFINITY, f64::INFINITY);
        let (mut axis_in, mut axis_out) = (0, 0);
        for a in 0..3 {
            if d[a] == 0.0 {
                if o[a] < lo[a] || o[a] > hi[a] {
                    return None;
                }
                continue;
            }
            let (t0, t1) = ((lo[a] - o[a]) / d[a], (hi[a] - o[a]) / d[a]);
            let (near, far) = if t0 < t1 { (t0, t1) } else { (t1, t0) };
            if near > t_in {
                t_in = near;
                axis_in = a;
            }
            if far < t_out {
                t_out = far;
                axis_out = a;
            }
        }
        if t_in > t_out || t_out <= MIN_HIT_DISTANCE {
            return None;
        }
        // From inside the box the ray sees the face it leaves through.
        let (t, axis) = if t_in > MIN_HIT_DISTANCE {
            (t_in, axis_in)
        } else {
            (t_out, axis_out)
        };
        let mut n = [0.0; 3];
        n[axis] = 1.0;
        Some(Hit {
            t,
            normal: facing(Vec3::from(n), ray.dir),
            reflectivity: self.reflectivity,
        })
    }
}

impl BoehlerStar {
    /// In-plane unit axes (u, v) with u along `up` projected into the plane.
    fn in_plane_axes(&self) -> (Vec3, Vec3) {
        let n = self.normal;
        let u = (self.up - n * self.up.dot(n))
            .unit()
            .unwrap_or(Vec3::new(1.0, 0.0, 0.0));
        (u, n.cross(u))
    }

    /// Whether the in-plane offset `local` (from the axis) lies on raised material.
    fn raised(&self, local: Vec3, u: Vec3, v: Vec3) -> bool {
        let r = local.norm();
        if r <= self.hub_radius {
            return true;
        }
        let theta = local
            .dot(v)
            .atan2(local.dot(u))
            .rem_euclid(std::f64::consts::TAU);
        let sector = (theta / (std::f64::consts::PI / self.spokes as f64)) as u64;
        sector.is_multiple_of(2)
    }

    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        let (u, v) = self.in_plane_axes();
        let n = self.normal;
        let hit = |t: f64, normal: Vec3| Hit {
            t,
            normal: facing(normal, ray.dir),
            reflectivity: self.reflectivity,
        };
        let back_center = self.center - n * self.step;
        let local_at = |p: Vec3, c: Vec3| {
            let l = p - c;
            l - n * l.dot(n)
        };
        let t_front = plane_t(ray, self.center, n);
        let t_back = plane_t(ray, back_center, n);
        if let Some(tf) = t_front {
            let lf = local_at(ray.at(tf), self.center);
            if lf.norm() <= self.radius && self.raised(lf, u, v) {
                return Some(hit(tf, n));
            }
        }
        let tb = t_back?;
        let lb = local_at(ray.at(tb), back_center);
        if lb.norm() > self.radius {
            return None;
        }
        if !self.raised(lb, u, v) {
            return Some(hit(tb, n));
        }
        // The ray went in through a gap (or past the rim) and ends under raised material:
        // it meets a side wall between the two planes. Walls: the radial planes at each
        // sector boundary and the hub cylinder. Take the nearest valid one.
        let t_lo = t_front.unwrap_or(MIN_HIT_DISTANCE).min(tb);
        let between = |t: f64| t > t_lo && t < tb;
        let mut best: Option<Hit> = None;
        let mut consider = |h: Hit| {
            if best.is_none_or(|b| h.t < b.t) {
                best = Some(h);
            }
        };
        let wedge = std::f64::consts::PI / self.spokes as f64;
        for k in 0..2 * self.spokes {
            let a = k as f64 * wedge;
            let radial = u * a.cos() + v * a.sin();
            let wall_normal = n.cross(radial);
            if let Some(t) = plane_t(ray, self.center, wall_normal) {
                let l = local_at(ray.at(t), self.center);
                let along = l.dot(radial);
                if between(t) && along >= self.hub_radius && along <= self.radius {
                    consider(hit(t, wall_normal));
                }
            }
        }
        if self.hub_radius > 0.0 {
            // |local(t)| = hub_radius: quadratic in t for the in-plane components.
            let o = local_at(ray.origin, self.center);
            let d = ray.dir - n * ray.dir.dot(n);
            let (a, b, c) = (d.dot(d), 2.0 * o.dot(d), o.dot(o) - self.hub_radius.powi(2));
            let disc = b * b - 4.0 * a * c;
            if a > 0.0 && disc >= 0.0 {
                for t in [
                    (-b - disc.sqrt()) / (2.0 * a),
                    (-b + disc.sqrt()) / (2.0 * a),
                ] {
                    if between(t) {
                        let radial = local_at(ray.at(t), self.center);
                        consider(hit(t, radial.unit().unwrap_or(n)));
                    }
                }
            }
        }
        // Past the rim the ray meets the outer edge of a spoke: that is where it is raised.
        Some(best.unwrap_or_else(|| hit(tb, n)))
    }
}

impl Primitive {
    pub fn intersect(&self, ray: &Ray) -> Option<Hit> {
        match self {
            Primitive::Plane(p) => p.intersect(ray),
            Primitive::Box(b) => b.intersect(ray),
            Primitive::Boehler(s) => s.intersect(ray),
        }
    }
}

/// The first hit of `ray` among `objects`.
pub fn first_hit(objects: &[Primitive], ray: &Ray) -> Option<Hit> {
    objects
        .iter()
        .filter_map(|o| o.intersect(ray))
        .min_by(|a, b| a.t.total_cmp(&b.t))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray {
            origin: o.into(),
            dir: Vec3::from(d).unit().unwrap(),
        }
    }

    fn star() -> BoehlerStar {
        BoehlerStar {
            center: Vec3::new(0.0, 0.0, 1.0),
            normal: Vec3::new(0.0, 0.0, -1.0),
            up: Vec3::new(0.0, 1.0, 0.0),
            radius: 0.05,
            hub_radius: 0.004,
            spokes: 8,
            step: 0.02,
            reflectivity: 0.8,
        }
    }

    #[test]
    fn plane_hit_distance_and_normal() {
        let p = Plane {
            point: Vec3::new(0.0, 0.0, 2.0),
            normal: Vec3::new(0.0, 0.0, 1.0),
            reflectivity: 0.5,
        };
        let h = p.intersect(&ray([0.0, 0.0, 0.0], [0.0, 0.6, 0.8])).unwrap();
        assert!((h.t - 2.5).abs() < 1e-12);
        assert_eq!(h.normal, Vec3::new(0.0, 0.0, -1.0));
        assert!(p
            .intersect(&ray([0.0, 0.0, 0.0], [0.0, 1.0, 0.0]))
            .is_none());
        assert!(p
            .intersect(&ray([0.0, 0.0, 0.0], [0.0, 0.0, -1.0]))
            .is_none());
    }

    #[test]
    fn box_hit_from_outside_and_inside() {
        let b = BoxShape {
            min: Vec3::new(-1.0, -1.0, 3.0),
            max: Vec3::new(1.0, 1.0, 4.0),
            reflectivity: 0.3,
        };
        let h = b.intersect(&ray([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])).unwrap();
        assert!((h.t - 3.0).abs() < 1e-12);
        assert_eq!(h.normal, Vec3::new(0.0, 0.0, -1.0));
        let inside = b.intersect(&ray([0.0, 0.0, 3.5], [1.0, 0.0, 0.0])).unwrap();
        assert!((inside.t - 1.0).abs() < 1e-12);
        assert!(b
            .intersect(&ray([0.0, 2.0, 0.0], [0.0, 0.0, 1.0]))
            .is_none());
    }

    #[test]
    fn star_front_gap_hub_and_rim() {
        let s = star();
        // Along the axis: the hub, on the front plane.
        let h = s.intersect(&ray([0.0, 0.0, 0.0], [0.0, 0.0, 1.0])).unwrap();
        assert!((h.t - 1.0).abs() < 1e-12);
        // Sector 0 (raised) starts at `up`; sector 1 (a gap) is the next pi/8.
        // In-plane v = n x u = (0,0,-1) x (0,1,0) = (1,0,0).
        let a0 = 0.5 * std::f64::consts::PI / 8.0;
        let a1 = 1.5 * std::f64::consts::PI / 8.0;
        let r = 0.03;
        let at = |a: f64| [r * a.sin(), r * a.cos(), 1.0];
        // Rays parallel to the axis isolate the sector test from the walls.
        let front = s
            .intersect(&ray([at(a0)[0], at(a0)[1], 0.0], [0.0, 0.0, 1.0]))
            .unwrap();
        assert!((front.t - 1.0).abs() < 1e-12);
        let gap = s
            .intersect(&ray([at(a1)[0], at(a1)[1], 0.0], [0.0, 0.0, 1.0]))
            .unwrap();
        assert!((gap.t - 1.02).abs() < 1e-12);
        assert!(s
            .intersect(&ray([0.06, 0.0, 0.0], [0.0, 0.0, 1.0]))
            .is_none());
    }

    #[test]
    fn oblique_ray_through_a_gap_meets_the_side_wall() {
        let s = star();
        // Enter the gap (sector 1, angles pi/8 .. 2pi/8 from up toward +x) close to the
        // boundary at pi/8 and travel across it: the spoke in sector 0 blocks the way.
        let b = std::f64::consts::PI / 8.0;
        let r = 0.03;
        let entry = Vec3::new(r * (b + 0.01).sin(), r * (b + 0.01).cos(), 1.0);
        // Direction rotating toward sector 0 (decreasing angle) while going deeper.
        let toward0 = Vec3::new(-(b).cos(), (b).sin(), 0.0);
        let dir = (toward0 * 0.5 + Vec3::new(0.0, 0.0, 1.0)).unit().unwrap();
        let origin = entry - dir * 0.5;
        let h = s.intersect(&Ray { origin, dir }).unwrap();
        let p = origin + dir * h.t;
        assert!(
            p.z > 1.0 && p.z < 1.02,
            "hit between the planes, at z={}",
            p.z
        );
        // On the radial boundary plane at angle pi/8.
        let radial = Vec3::new(b.sin(), b.cos(), 0.0);
        let normal = Vec3::new(0.0, 0.0, -1.0).cross(radial);
        assert!((p - Vec3::new(0.0, 0.0, 1.0)).dot(normal).abs() < 1e-12);
    }
}
