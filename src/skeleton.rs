//! The canonical hand skeleton: joint order, joint names and bones, shared by device and host.
//!
//! Order (DESIGN.md): 0 wrist; 1-4 thumb CMC, MCP, IP, tip; 5-8 index MCP, PIP, DIP, tip;
//! 9-12 middle; 13-16 ring; 17-20 little. Every loader maps its dataset's order to this one.

/// Number of joints in the canonical skeleton.
pub const NUM_JOINTS: usize = 21;

/// Number of fingers (thumb first).
pub const NUM_FINGERS: usize = 5;

/// Index of the wrist joint.
pub const WRIST: usize = 0;

/// Canonical joint names, in canonical order.
pub const JOINT_NAMES: [&str; NUM_JOINTS] = [
    "wrist",
    "thumb_cmc",
    "thumb_mcp",
    "thumb_ip",
    "thumb_tip",
    "index_mcp",
    "index_pip",
    "index_dip",
    "index_tip",
    "middle_mcp",
    "middle_pip",
    "middle_dip",
    "middle_tip",
    "ring_mcp",
    "ring_pip",
    "ring_dip",
    "ring_tip",
    "little_mcp",
    "little_pip",
    "little_dip",
    "little_tip",
];

/// The fingers, thumb first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Finger {
    Thumb,
    Index,
    Middle,
    Ring,
    Little,
}

impl Finger {
    /// All fingers in canonical order.
    pub const ALL: [Finger; NUM_FINGERS] = [Finger::Thumb, Finger::Index, Finger::Middle, Finger::Ring, Finger::Little];

    /// Position of the finger in [`Finger::ALL`].
    pub fn index(self) -> usize {
        self as usize
    }

    /// The finger's four joints, from the palm outwards (base, second, third, tip).
    pub fn joints(self) -> [usize; 4] {
        let base = 1 + 4 * self.index();
        [base, base + 1, base + 2, base + 3]
    }

    /// Lower-case name (`thumb`, `index`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Finger::Thumb => "thumb",
            Finger::Index => "index",
            Finger::Middle => "middle",
            Finger::Ring => "ring",
            Finger::Little => "little",
        }
    }
}

/// Fingertip joint indices, thumb first.
pub const FINGERTIPS: [usize; NUM_FINGERS] = [4, 8, 12, 16, 20];

/// Bones as (parent, child) joint pairs; 20 bones, each finger chain hangs from the wrist.
pub const BONES: [(usize, usize); NUM_JOINTS - 1] = [
    (0, 1),
    (1, 2),
    (2, 3),
    (3, 4),
    (0, 5),
    (5, 6),
    (6, 7),
    (7, 8),
    (0, 9),
    (9, 10),
    (10, 11),
    (11, 12),
    (0, 13),
    (13, 14),
    (14, 15),
    (15, 16),
    (0, 17),
    (17, 18),
    (18, 19),
    (19, 20),
];

/// Parent of each joint in the kinematic tree (`None` for the wrist).
pub fn parent(joint: usize) -> Option<usize> {
    if joint == WRIST || joint >= NUM_JOINTS {
        return None;
    }
    BONES.iter().find(|&&(_, c)| c == joint).map(|&(p, _)| p)
}

/// Looks a joint up by its canonical name.
pub fn joint_index(name: &str) -> Option<usize> {
    JOINT_NAMES.iter().position(|&n| n == name)
}

/// Which finger a joint belongs to (`None` for the wrist).
pub fn finger_of(joint: usize) -> Option<Finger> {
    if joint == WRIST || joint >= NUM_JOINTS {
        return None;
    }
    Finger::ALL.get((joint - 1) / 4).copied()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_joint_but_the_wrist_has_exactly_one_parent_bone() {
        for j in 1..NUM_JOINTS {
            assert_eq!(BONES.iter().filter(|&&(_, c)| c == j).count(), 1, "joint {j}");
        }
        assert_eq!(parent(WRIST), None);
        assert_eq!(parent(4), Some(3));
        assert_eq!(parent(5), Some(0));
        assert_eq!(parent(20), Some(19));
    }

    #[test]
    fn finger_joint_ranges_match_the_canonical_order() {
        assert_eq!(Finger::Thumb.joints(), [1, 2, 3, 4]);
        assert_eq!(Finger::Little.joints(), [17, 18, 19, 20]);
        for f in Finger::ALL {
            assert_eq!(f.joints()[3], FINGERTIPS[f.index()]);
            for j in f.joints() {
                assert_eq!(finger_of(j), Some(f));
                assert!(JOINT_NAMES[j].starts_with(f.name()));
            }
        }
        assert_eq!(joint_index("middle_dip"), Some(11));
        assert_eq!(joint_index("pinky"), None);
    }
}
