//! The UI's colours: one per intention, the same in every view (the cell's
//! regions, the ribbons, the tree bars, the lab's chart), from the
//! Okabe–Ito palette, which stays distinguishable under the common forms of
//! colour blindness (Okabe and Ito, *Color Universal Design*, 2002; Wong,
//! Nature Methods 8, 441, 2011).
//!
//! | intention | colour |
//! |---|---|
//! | regions `0`–`3` | orange, sky blue, bluish green, reddish purple |
//! | `prep` | grey (nothing there to push) |
//! | `failure_recovery` | vermillion |
//! | `coexistence` | blue (also the Coexistence mode) |
//! | `cooperation`, `normal` | yellow (a cooperation, tracked or verified) |
//! | `abnormal` | black (a cooperation the VT tree rejects) |
//!
//! Any other name (a lab tree's, a workcell's own regions) takes one of the
//! region colours by a hash of its name: stable, but not unique.
//! The CSS (`static/style.css`) names the same colours as variables.

pub const ORANGE: &str = "#E69F00";
pub const SKY_BLUE: &str = "#56B4E9";
pub const BLUISH_GREEN: &str = "#009E73";
pub const YELLOW: &str = "#F0E442";
pub const BLUE: &str = "#0072B2";
pub const VERMILLION: &str = "#D55E00";
pub const REDDISH_PURPLE: &str = "#CC79A7";
pub const BLACK: &str = "#000000";
pub const GREY: &str = "#999999";

/// The regions' colours, in the order of the default regions `0`–`3`.
const REGIONS: [&str; 4] = [ORANGE, SKY_BLUE, BLUISH_GREEN, REDDISH_PURPLE];

/// The colour of an intention (a node's or a region's name).
pub fn colour(name: &str) -> &'static str {
    use tandem_shared::flow::cell::names;
    match name {
        "0" => REGIONS[0],
        "1" => REGIONS[1],
        "2" => REGIONS[2],
        "3" => REGIONS[3],
        names::PREP => GREY,
        names::FAILURE_RECOVERY => VERMILLION,
        names::COEXISTENCE => BLUE,
        names::COOPERATION | names::NORMAL => YELLOW,
        names::ABNORMAL => BLACK,
        other => {
            let hash = other.bytes().fold(7u32, |h, b| h.wrapping_mul(31).wrapping_add(b as u32));
            REGIONS[(hash % REGIONS.len() as u32) as usize]
        }
    }
}
