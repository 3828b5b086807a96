//! Serde helpers: points and vectors as `[x, y, z]` on the wire and in
//! config files, with an error that says so (nalgebra's own says "expected a
//! matrix array"). Types stay nalgebra's in the code; only their encoding is
//! pinned here, so the golden files hold whichever type a field uses.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Deserializer, Serialize, Serializer};

/// `#[serde(with = "crate::xyz::point")]` for a `Point3<f64>`.
pub mod point {
    use super::*;

    pub fn serialize<S: Serializer>(p: &Point3<f64>, s: S) -> Result<S::Ok, S::Error> {
        [p.x, p.y, p.z].serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Point3<f64>, D::Error> {
        Ok(Point3::from(<[f64; 3]>::deserialize(d)?))
    }
}

/// `#[serde(with = "crate::xyz::option_point")]` for an `Option<Point3<f64>>`
/// (`null` when absent, unless the field also skips it).
pub mod option_point {
    use super::*;

    pub fn serialize<S: Serializer>(p: &Option<Point3<f64>>, s: S) -> Result<S::Ok, S::Error> {
        p.map(|p| [p.x, p.y, p.z]).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Point3<f64>>, D::Error> {
        Ok(Option::<[f64; 3]>::deserialize(d)?.map(Point3::from))
    }
}

/// `#[serde(with = "crate::xyz::vector")]` for a `Vector3<f64>`.
pub mod vector {
    use super::*;

    pub fn serialize<S: Serializer>(v: &Vector3<f64>, s: S) -> Result<S::Ok, S::Error> {
        [v.x, v.y, v.z].serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vector3<f64>, D::Error> {
        Ok(Vector3::from(<[f64; 3]>::deserialize(d)?))
    }
}

/// `#[serde(with = "crate::xyz::option_vector")]` for an `Option<Vector3<f64>>`.
pub mod option_vector {
    use super::*;

    pub fn serialize<S: Serializer>(v: &Option<Vector3<f64>>, s: S) -> Result<S::Ok, S::Error> {
        v.map(|v| [v.x, v.y, v.z]).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<Vector3<f64>>, D::Error> {
        Ok(Option::<[f64; 3]>::deserialize(d)?.map(Vector3::from))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq, Serialize, Deserialize)]
    struct Fields {
        #[serde(with = "point")]
        p: Point3<f64>,
        #[serde(with = "option_point")]
        q: Option<Point3<f64>>,
        #[serde(with = "vector")]
        v: Vector3<f64>,
    }

    #[test]
    fn points_and_vectors_are_three_numbers_on_the_wire() {
        let f = Fields { p: Point3::new(0.5, -1.0, 2.25), q: None, v: Vector3::new(0.0, 1e-3, 3.0) };
        let json = serde_json::to_string(&f).unwrap();
        assert_eq!(json, r#"{"p":[0.5,-1.0,2.25],"q":null,"v":[0.0,0.001,3.0]}"#);
        assert_eq!(serde_json::from_str::<Fields>(&json).unwrap(), f);
        let with_q: Fields = serde_json::from_str(r#"{"p":[0,0,0],"q":[1,2,3],"v":[0,0,0]}"#).unwrap();
        assert_eq!(with_q.q, Some(Point3::new(1.0, 2.0, 3.0)));
        let err = serde_json::from_str::<Fields>(r#"{"p":[0,0],"q":null,"v":[0,0,0]}"#).unwrap_err();
        assert!(err.to_string().contains("array of length 3"), "{err}");
    }
}
