//! Static obstacles: the four shapes a scene is made of, their outlines, distances and ray casts.

use serde::{Deserialize, Serialize};

use crate::error::Error;
use crate::geometry::{Point, Polygon, ellipse_polygon, ray_ellipse};

/// One static obstacle, in the world frame (`[scene] obstacles = [{ shape = "circle", at = [1, 0.5], ... }]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum Obstacle {
    /// A circle (a post, a tree trunk) of `radius` centred at `at`.
    Circle { at: Point, radius: f64 },
    /// An ellipse of semi-axes `radii` (along its own x and y) centred at `at`, turned by `yaw` (rad).
    Ellipse {
        at: Point,
        radii: [f64; 2],
        #[serde(default)]
        yaw: f64,
    },
    /// A box of `size` (length along its own x, width along y) centred at `at`, turned by `yaw` (rad).
    Box {
        at: Point,
        size: [f64; 2],
        #[serde(default)]
        yaw: f64,
    },
    /// A wall from `from` to `to`, `thickness` thick (0.05 m by default), centred on that line.
    Wall {
        from: Point,
        to: Point,
        #[serde(default = "default_wall_thickness")]
        thickness: f64,
    },
}

fn default_wall_thickness() -> f64 {
    0.05
}

impl Obstacle {
    /// The obstacle as a convex polygon for distances (an ellipse or a circle as its circumscribing polygon).
    pub fn polygon(&self) -> Polygon {
        match *self {
            Obstacle::Circle { at, radius } => ellipse_polygon(at, 0.0, [radius, radius]),
            Obstacle::Ellipse { at, radii, yaw } => ellipse_polygon(at, yaw, radii),
            Obstacle::Box { at, size, yaw } => Polygon::rectangle(at, yaw, size),
            Obstacle::Wall { .. } => {
                let (centre, yaw, size) = self.as_box().expect("a wall is a box");
                Polygon::rectangle(centre, yaw, size)
            }
        }
    }

    /// A box or a wall as (centre, yaw, size), the form a physics engine's cuboid takes.
    pub fn as_box(&self) -> Option<(Point, f64, [f64; 2])> {
        match *self {
            Obstacle::Box { at, size, yaw } => Some((at, yaw, size)),
            Obstacle::Wall { from, to, thickness } => {
                let (dx, dy) = (to[0] - from[0], to[1] - from[1]);
                let centre = [(from[0] + to[0]) / 2.0, (from[1] + to[1]) / 2.0];
                Some((centre, dy.atan2(dx), [dx.hypot(dy), thickness]))
            }
            _ => None,
        }
    }

    /// Distance from the convex polygon `body` to the obstacle (0 on contact).
    pub fn distance(&self, body: &Polygon) -> f64 {
        self.distance_with(&self.polygon(), body)
    }

    /// [`Obstacle::distance`] with the obstacle's outline ([`Obstacle::polygon`]) already built, as a scene
    /// that measures every step keeps it.
    pub fn distance_with(&self, outline: &Polygon, body: &Polygon) -> f64 {
        match *self {
            // A circle's distance is exact: the body's distance to its centre, less the radius.
            Obstacle::Circle { at, radius } => (body.distance_to_point(at) - radius).max(0.0),
            _ => body.distance(outline),
        }
    }

    /// The length of a ray from `origin` along the unit vector `dir` to the obstacle, or `None`.
    pub fn ray_cast(&self, origin: Point, dir: Point) -> Option<f64> {
        self.ray_cast_with(&self.polygon(), origin, dir)
    }

    /// [`Obstacle::ray_cast`] with the obstacle's outline already built (circles and ellipses are cast exactly and
    /// do not read it).
    pub fn ray_cast_with(&self, outline: &Polygon, origin: Point, dir: Point) -> Option<f64> {
        match *self {
            Obstacle::Circle { at, radius } => ray_ellipse(origin, dir, at, 0.0, [radius, radius]),
            Obstacle::Ellipse { at, radii, yaw } => ray_ellipse(origin, dir, at, yaw, radii),
            _ => outline.ray_cast(origin, dir),
        }
    }

    /// Checks the sizes, naming `key` (the obstacle's place in the config).
    pub fn validate(&self, key: &str) -> Result<(), Error> {
        let positive = |what: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(Error::config(key, format!("{what} must be a positive number of metres, got {v}")))
            }
        };
        let finite = |what: &str, v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                Ok(())
            } else {
                Err(Error::config(key, format!("{what} must be finite, got {v:?}")))
            }
        };
        match self {
            Obstacle::Circle { at, radius } => {
                finite("at", at)?;
                positive("radius", *radius)
            }
            Obstacle::Ellipse { at, radii, yaw } => {
                finite("at and yaw", &[at[0], at[1], *yaw])?;
                positive("radii[0]", radii[0])?;
                positive("radii[1]", radii[1])
            }
            Obstacle::Box { at, size, yaw } => {
                finite("at and yaw", &[at[0], at[1], *yaw])?;
                positive("size[0]", size[0])?;
                positive("size[1]", size[1])
            }
            Obstacle::Wall { from, to, thickness } => {
                finite("from and to", &[from[0], from[1], to[0], to[1]])?;
                positive("the wall's length", (to[0] - from[0]).hypot(to[1] - from[1]))?;
                positive("thickness", *thickness)
            }
        }
    }
}
