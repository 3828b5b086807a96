//! Serde helpers: points and vectors as `[x, y, z]` in config files, with an
//! error that says so (nalgebra's own says "expected a matrix array").

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Deserializer, Serializer};

/// `#[serde(with = "crate::xyz::point")]` for a `Point3<f64>`.
pub mod point {
    use super::*;

    pub fn serialize<S: Serializer>(p: &Point3<f64>, s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&[p.x, p.y, p.z], s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Point3<f64>, D::Error> {
        Ok(Point3::from(<[f64; 3]>::deserialize(d)?))
    }
}

/// `#[serde(with = "crate::xyz::option_vector")]` for an `Option<Vector3<f64>>`.
pub mod option_vector {
    use super::*;

    pub fn serialize<S: Serializer>(v: &Option<Vector3<f64>>, s: S) -> Result<S::Ok, S::Error> {
        serde::Serialize::serialize(&v.map(|v| [v.x, v.y, v.z]), s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vector3<f64>>, D::Error> {
        Ok(Option::<[f64; 3]>::deserialize(d)?.map(Vector3::from))
    }
}
