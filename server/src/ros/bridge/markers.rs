//! RViz's view of a frame (`/tandem/markers`).

use nalgebra::Vector3;
use tandem_shared::protocol::StateFrame;

use crate::foxglove_view::{posterior, region_rgba};
use crate::ros::BASE_FRAME;
use crate::ros::msgs::{ColorRgba, Header, Marker, MarkerArray, Pose, Time, Xyz};

/// RViz's view of a frame: each region shaded by its posterior (grey at 0,
/// bluish green at 1, as in Foxglove's scene: `foxglove_view::region_rgba`), and the fused wrist as a red sphere (deleted while there is
/// none), in the base frame, stamped `stamp`.
pub fn markers(frame: &StateFrame, regions: &[tandem_shared::Region], stamp: Time) -> MarkerArray {
    let header = Header { stamp, frame_id: BASE_FRAME.into() };
    let mut markers: Vec<Marker> = regions
        .iter()
        .enumerate()
        .map(|(i, region)| {
            let [r, g, b, a] = region_rgba(posterior(frame, &region.name)).map(|c| c as f32);
            let size = region.half_size.map_or(Vector3::repeat(0.05), |h| h * 2.0);
            Marker {
                header: header.clone(),
                ns: "tandem/regions".into(),
                id: i as i32,
                kind: Marker::CUBE,
                action: Marker::ADD,
                pose: Pose { position: xyz(&region.center.coords), ..Default::default() },
                scale: Xyz { x: size.x, y: size.y, z: size.z.max(0.005) },
                color: ColorRgba { r, g, b, a },
                text: region.name.clone(),
                ..Default::default()
            }
        })
        .collect();
    let wrist = Marker {
        header,
        ns: "tandem/wrist".into(),
        id: 0,
        kind: Marker::SPHERE,
        scale: Xyz { x: 0.06, y: 0.06, z: 0.06 },
        color: ColorRgba { r: 0.9, g: 0.2, b: 0.1, a: 0.9 },
        ..Default::default()
    };
    markers.push(match frame.wrist {
        Some(w) => Marker {
            action: Marker::ADD,
            pose: Pose { position: Xyz { x: w[0], y: w[1], z: w[2] }, ..Default::default() },
            ..wrist
        },
        None => Marker { action: Marker::DELETE, ..wrist },
    });
    MarkerArray { markers }
}

pub(super) fn xyz(v: &Vector3<f64>) -> Xyz {
    Xyz { x: v.x, y: v.y, z: v.z }
}
