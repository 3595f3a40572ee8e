//! Just enough YAML for `metadata.yaml`: a tree of maps, sequences and scalars built from
//! saphyr-parser's events (aliases are taken as null; rosbag2 writes none).

use saphyr_parser::{Event, Parser};

#[derive(Debug, Clone, PartialEq)]
pub enum Node {
    Null,
    Scalar(String),
    Seq(Vec<Node>),
    Map(Vec<(String, Node)>),
}

/// Nesting deeper than this is refused (metadata.yaml nests four levels).
const MAX_DEPTH: usize = 64;

impl Node {
    pub fn get(&self, key: &str) -> Option<&Node> {
        match self {
            Node::Map(m) => m.iter().find(|(k, _)| k == key).map(|(_, v)| v),
            _ => None,
        }
    }

    pub fn str(&self) -> Option<&str> {
        match self {
            Node::Scalar(s) => Some(s),
            _ => None,
        }
    }

    pub fn seq(&self) -> &[Node] {
        match self {
            Node::Seq(v) => v,
            _ => &[],
        }
    }
}

enum Frame {
    Seq(Vec<Node>),
    /// Entries, and a key waiting for its value.
    Map(Vec<(String, Node)>, Option<String>),
}

/// The first document of `text`.
pub fn parse(text: &str) -> Result<Node, String> {
    let mut stack: Vec<Frame> = Vec::new();
    let mut root: Option<Node> = None;
    for ev in Parser::new_from_str(text) {
        let (ev, span) = ev.map_err(|e| e.to_string())?;
        let node = match ev {
            Event::Scalar(v, ..) => Node::Scalar(v.into_owned()),
            Event::Alias(_) => Node::Null,
            Event::SequenceStart(..) | Event::MappingStart(..) => {
                if stack.len() >= MAX_DEPTH {
                    return Err(format!(
                        "nested deeper than {MAX_DEPTH} at line {}",
                        span.start.line()
                    ));
                }
                stack.push(if matches!(ev, Event::SequenceStart(..)) {
                    Frame::Seq(Vec::new())
                } else {
                    Frame::Map(Vec::new(), None)
                });
                continue;
            }
            Event::SequenceEnd | Event::MappingEnd => match stack.pop() {
                Some(Frame::Seq(v)) => Node::Seq(v),
                Some(Frame::Map(m, _)) => Node::Map(m),
                None => return Err("unbalanced document".into()),
            },
            Event::DocumentEnd | Event::StreamEnd if root.is_some() => break,
            _ => continue,
        };
        match stack.last_mut() {
            None => {
                root = Some(node);
            }
            Some(Frame::Seq(v)) => v.push(node),
            Some(Frame::Map(m, key)) => match key.take() {
                None => match node {
                    Node::Scalar(k) => *key = Some(k),
                    _ => {
                        return Err(format!(
                            "a map key that is not a scalar at line {}",
                            span.start.line()
                        ));
                    }
                },
                Some(k) => m.push((k, node)),
            },
        }
    }
    Ok(root.unwrap_or(Node::Null))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn metadata_shape() {
        let t = "rosbag2_bagfile_information:\n  version: 5\n  storage_identifier: sqlite3\n  relative_file_paths:\n    - a_0.db3\n    - a_1.db3\n  topics_with_message_count:\n    - topic_metadata:\n        name: /d\n        type: sensor_msgs/msg/Image\n      message_count: 3\n  compression_format: \"\"\n";
        let n = parse(t).unwrap();
        let i = n.get("rosbag2_bagfile_information").unwrap();
        assert_eq!(i.get("storage_identifier").unwrap().str(), Some("sqlite3"));
        let files: Vec<_> = i
            .get("relative_file_paths")
            .unwrap()
            .seq()
            .iter()
            .map(|f| f.str().unwrap())
            .collect();
        assert_eq!(files, ["a_0.db3", "a_1.db3"]);
        let t0 = &i.get("topics_with_message_count").unwrap().seq()[0];
        assert_eq!(t0.get("message_count").unwrap().str(), Some("3"));
        assert_eq!(
            t0.get("topic_metadata").unwrap().get("name").unwrap().str(),
            Some("/d")
        );
        assert_eq!(i.get("compression_format").unwrap().str(), Some(""));
        assert!(parse("a: [1, 2").is_err());
        assert_eq!(parse("").unwrap(), Node::Null);
        let deep = "[".repeat(100) + &"]".repeat(100);
        assert!(parse(&deep).is_err());
    }
}
