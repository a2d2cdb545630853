//! The SYNC2 echo: the robot's identity as three NUL-terminated strings (name, class,
//! subclass), e.g. `"omnipilot-sim"`, `"Pioneer"`, `"p3dx-sh"`. Pure, no I/O.

use super::command::id;
use super::packet::{Packet, PacketError};

/// Who the robot says it is in its SYNC2 echo.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RobotIdentity {
    pub name: String,
    pub class: String,
    pub subclass: String,
}

impl RobotIdentity {
    pub fn new(name: &str, class: &str, subclass: &str) -> Self {
        Self {
            name: name.into(),
            class: class.into(),
            subclass: subclass.into(),
        }
    }

    /// Parses the SYNC2 echo arguments. Tolerant: missing strings are empty, a missing final
    /// NUL ends the string at the packet end, bytes that are not UTF-8 are replaced.
    pub fn parse(args: &[u8]) -> Self {
        let mut parts = args
            .split(|&b| b == 0)
            .map(|s| String::from_utf8_lossy(s).into_owned());
        Self {
            name: parts.next().unwrap_or_default(),
            class: parts.next().unwrap_or_default(),
            subclass: parts.next().unwrap_or_default(),
        }
    }

    /// The SYNC2 echo packet carrying this identity. Fails if the strings do not fit.
    pub fn to_packet(&self) -> Result<Packet, PacketError> {
        let mut args =
            Vec::with_capacity(self.name.len() + self.class.len() + self.subclass.len() + 3);
        for s in [&self.name, &self.class, &self.subclass] {
            // A NUL inside a string would split it on the other side; drop it.
            args.extend(s.bytes().filter(|&b| b != 0));
            args.push(0);
        }
        Packet::new(id::SYNC2, &args)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    #[test]
    fn sync2_bytes() {
        let p = RobotIdentity::new("ab", "P", "x").to_packet().unwrap();
        assert_eq!(p.id(), 2);
        assert_eq!(p.args(), b"ab\0P\0x\0");
    }

    #[test]
    fn tolerant_parse() {
        assert_eq!(
            RobotIdentity::parse(b"only"),
            RobotIdentity::new("only", "", "")
        );
        assert_eq!(RobotIdentity::parse(b""), RobotIdentity::default());
        assert_eq!(
            RobotIdentity::parse(b"a\0b\0c\0extra\0"),
            RobotIdentity::new("a", "b", "c")
        );
    }

    proptest! {
        #[test]
        fn identity_round_trips(name in "[ -~]{0,40}", class in "[ -~]{0,40}", sub in "[ -~]{0,40}") {
            let id = RobotIdentity::new(&name, &class, &sub);
            let p = id.to_packet().unwrap();
            prop_assert_eq!(RobotIdentity::parse(p.args()), id);
        }
    }
}
