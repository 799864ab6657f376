//! The PIL link's lines (`myohand_device::pil`), as the target's side serves them: any bytes
//! from the host are split into lines, each refused with a BEL or served with exactly one
//! terminal answer (or an action for the board), never a panic, and every request that
//! parses writes back as the same line's meaning. The host's side parses any line too.
#![no_main]
use libfuzzer_sys::fuzz_target;
use myohand_device::hand::{Hand, ResetCause};
use myohand_device::pil::{Action, Answer, Lines, Request, Target};
use myohand_device::{Node, RamNvm};

fuzz_target!(|data: &[u8]| {
    let mut node = Node::new(16, RamNvm::default(), 0);
    let mut hand = Hand::new(&node);
    let mut boot = vec![];
    let mut target = Target::boot(&mut node, &mut hand, ResetCause::PowerOn, &mut |a| boot.push(a));
    assert!(matches!(boot.last(), Some(Answer::Done { .. })));
    let mut lines = Lines::default();
    let mut refused = 0;
    for &b in data {
        let Some(line) = lines.push(b) else { continue };
        if let Ok(l) = line {
            let _ = Answer::parse(l);
            if let Ok(r) = Request::parse(l) {
                assert_eq!(Request::parse(r.encode().as_bytes()), Ok(r), "written back");
            }
        }
        let mut answers = vec![];
        let action = target.serve(line, &mut |a| answers.push(a));
        let terminals = answers.iter().filter(|a| a.is_terminal()).count();
        match action {
            Action::None | Action::Feed | Action::Unsafe if answers.last() == Some(&Answer::Refused) => refused += 1,
            Action::None | Action::Feed | Action::Unsafe => assert_eq!(terminals, 1, "{answers:?}"),
            // The board answers these itself.
            Action::Figures | Action::Workload(..) | Action::Inject(_) => assert_eq!(terminals, 0),
        }
        // The frames come before the terminal line.
        assert!(answers.iter().rev().skip(1).all(|a| !a.is_terminal()), "{answers:?}");
    }
    assert_eq!(target.refused, refused);
});
