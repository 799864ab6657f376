//! The checked-in EDS and reference table are exactly what the declaration generates.
//! Regenerate with `MYOHAND_BLESS=1 cargo test -p myohand-od --test generated_files`.

use std::path::Path;

fn check(file: &str, generated: String) {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join(file);
    if std::env::var_os("MYOHAND_BLESS").is_some() {
        std::fs::write(&path, &generated).unwrap();
    }
    let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
    assert!(
        on_disk == generated,
        "{file} differs from what od/src/table.rs generates; run \
         `MYOHAND_BLESS=1 cargo test -p myohand-od --test generated_files` and commit the result"
    );
}

#[test]
fn eds_file_matches_the_declaration() {
    check("myohand.eds", myohand_od::eds::generate());
}

#[test]
fn objects_reference_matches_the_declaration() {
    check("OBJECTS.md", myohand_od::docs::generate());
}
