//! Human-readable tables of the shared definitions (`egograsp-host taxonomy`, `joints`).

use egograsp::skeleton::{BONES, JOINT_NAMES};
use egograsp::taxonomy::{Cutkosky, FEIX};

/// The Feix table with each type's Cutkosky class, one line a type.
pub fn taxonomy_table() -> String {
    let mut s =
        format!("{:>4}  {:<24} {:<13} {:<5} {:>3}  {}\n", "feix", "name", "kind", "opp.", "cut", "cutkosky name");
    for info in &FEIX {
        let c = Cutkosky::new(info.cutkosky).map(|c| c.name()).unwrap_or("?");
        s.push_str(&format!(
            "{:>4}  {:<24} {:<13} {:<5} {:>3}  {}\n",
            info.number,
            info.name,
            format!("{:?}", info.kind),
            format!("{:?}", info.opposition),
            info.cutkosky,
            c
        ));
    }
    s
}

/// The canonical joints with their parents.
pub fn joint_table() -> String {
    let mut s = String::from("  id  name          parent\n");
    for (j, name) in JOINT_NAMES.iter().enumerate() {
        let parent = BONES.iter().find(|&&(_, c)| c == j).map(|&(p, _)| JOINT_NAMES[p]).unwrap_or("-");
        s.push_str(&format!("{j:>4}  {name:<13} {parent}\n"));
    }
    s
}

#[cfg(test)]
mod tests {
    #[test]
    fn tables_have_a_line_per_entry() {
        assert_eq!(super::taxonomy_table().lines().count(), 34);
        assert_eq!(super::joint_table().lines().count(), 22);
        assert!(super::taxonomy_table().contains("Palmar                   Power         Palm   17  Platform"));
    }
}
