//! A reply's text as the model writes it, turned into what OpenAI's API sends: content deltas,
//! then (when the model opens a call) the call's name and its `arguments` text in fragments,
//! and at the end the message. Text that may still turn into the opening tag or a stop text
//! is held back until it is known not to, so a client never sees half a tag; a stop text ends
//! the content and is not part of it, as OpenAI's servers do.

use super::grammar::CLOSERS;
use serde_json::Value;

/// One piece of a streamed answer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Delta {
    /// More content text.
    Content(String),
    /// A call begins: its id and the tool's name.
    CallStart {
        /// `call_…`, unique per request.
        id: String,
        /// The tool.
        name: String,
    },
    /// More of the call's `arguments` text.
    Arguments(String),
}

/// A call the reply made.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Call {
    /// Its id.
    pub id: String,
    /// The tool.
    pub name: String,
    /// The arguments, a JSON object as text.
    pub arguments: String,
}

/// Why decoding ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ended {
    /// The model ended the reply, or the grammar accepts nothing more, or a stop text.
    Stop,
    /// `max_tokens` was reached.
    Length,
}

/// The answer once decoding ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Finished {
    /// Deltas not yet sent.
    pub deltas: Vec<Delta>,
    /// The whole content (`None` when a call came with no text before it).
    pub content: Option<String>,
    /// The call, when one was completed.
    pub call: Option<Call>,
    /// `stop`, `length` or `tool_calls`.
    pub finish_reason: &'static str,
}

/// The reply so far and how much of it was sent.
#[derive(Debug)]
pub struct ReplyStream {
    text: String,
    calls: bool,
    stops: Vec<String>,
    sent: usize,
    call_at: Option<usize>,
    args_at: Option<usize>,
    args_sent: usize,
    stopped_at: Option<usize>,
    id: String,
}

/// What may stand right before a call's object and is not content: the tag, a fence, the
/// planner's `[action]`.
const OPENERS: [&str; 4] = ["<tool_call>\n", "```json\n", "```\n", "[action]"];

impl ReplyStream {
    /// A reply that may open a call when `calls`, ended early by any of `stops`; its call, if
    /// any, is named `id`.
    pub fn new(calls: bool, stops: Vec<String>, id: String) -> Self {
        Self {
            text: String::new(),
            calls,
            stops,
            sent: 0,
            call_at: None,
            args_at: None,
            args_sent: 0,
            stopped_at: None,
            id,
        }
    }

    /// Whether a stop text ended the reply (decoding should end too).
    pub fn stopped(&self) -> bool {
        self.stopped_at.is_some()
    }

    /// Take the next piece of generated text; the deltas it makes sendable.
    pub fn push(&mut self, piece: &str) -> Vec<Delta> {
        let mut out = Vec::new();
        if self.stopped() {
            return out;
        }
        self.text.push_str(piece);
        if self.call_at.is_none() {
            if let Some(at) = self.first_stop() {
                self.stopped_at = Some(at);
                self.send_content(at, &mut out);
                return out;
            }
            if self.calls
                && let Some(at) = find_head(&self.text)
            {
                self.call_at = Some(at);
                let end = content_end(&self.text[..at]);
                self.send_content(end, &mut out);
            } else {
                let safe = self.safe_end();
                self.send_content(safe, &mut out);
            }
        }
        if self.call_at.is_some() {
            self.advance_call(&mut out);
        }
        out
    }

    /// The answer, once decoding ended for `why`.
    pub fn finish(mut self, why: Ended) -> Finished {
        let mut deltas = Vec::new();
        let Some(call_at) = self.call_at else {
            let end = self.stopped_at.unwrap_or(self.text.len());
            self.send_content(end, &mut deltas);
            let finish_reason = if why == Ended::Length && !self.stopped() { "length" } else { "stop" };
            return Finished { deltas, content: Some(self.text[..end].to_string()), call: None, finish_reason };
        };
        let content = Some(self.text[..content_end(&self.text[..call_at])].to_string()).filter(|c| !c.is_empty());
        let call = self.complete_call();
        if let Some(call) = &call {
            let start = self.args_at.expect("a complete call has its arguments") + self.args_sent;
            let rest = &self.text[start..start + (call.arguments.len() - self.args_sent)];
            if !rest.is_empty() {
                deltas.push(Delta::Arguments(rest.to_string()));
            }
        }
        let finish_reason = if call.is_some() { "tool_calls" } else { "length" };
        Finished { deltas, content, call, finish_reason }
    }

    /// The call, if its text is complete and parses.
    fn complete_call(&self) -> Option<Call> {
        let args_at = self.args_at?;
        let body = self.text[args_at..].trim_end();
        let body = CLOSERS.iter().find_map(|c| body.strip_suffix(c.trim_start())).unwrap_or(body).trim_end();
        let arguments = body.strip_suffix('}')?;
        let value: Value = serde_json::from_str(arguments).ok()?;
        let (name, _) = self.call_name()?;
        let arguments = arguments.trim_end();
        value.is_object().then(|| Call { id: self.id.clone(), name, arguments: arguments.to_string() })
    }

    /// The called tool's name and where its arguments begin, once both are written.
    fn call_name(&self) -> Option<(String, usize)> {
        let call_at = self.call_at?;
        let name_at = call_at + head_len(&self.text[call_at..])?;
        let (name, _) = self.text[name_at..].split_once('"')?;
        let after = name_at + name.len() + 1;
        let args = after
            + matched(
                &self.text[after..],
                &[
                    Skip::Space,
                    Skip::Text(","),
                    Skip::Space,
                    Skip::Text("\"arguments\""),
                    Skip::Space,
                    Skip::Text(":"),
                    Skip::Space,
                ],
            )?;
        // The arguments have begun only once their first character is written.
        (args < self.text.len()).then(|| (name.to_string(), args))
    }

    fn advance_call(&mut self, out: &mut Vec<Delta>) {
        if self.args_at.is_none() {
            let Some((name, args_at)) = self.call_name() else { return };
            self.args_at = Some(args_at);
            out.push(Delta::CallStart { id: self.id.clone(), name });
        }
        let args_at = self.args_at.expect("just set");
        // Everything from the last '}' on (and the space before it) may be the end of the call
        // object: held back.
        let region = &self.text[args_at..];
        let hold = region.rfind('}').map_or(region.len(), |brace| region[..brace].trim_end().len());
        if hold > self.args_sent {
            out.push(Delta::Arguments(region[self.args_sent..hold].to_string()));
            self.args_sent = hold;
        }
    }

    fn send_content(&mut self, end: usize, out: &mut Vec<Delta>) {
        if end > self.sent {
            out.push(Delta::Content(self.text[self.sent..end].to_string()));
            self.sent = end;
        }
    }

    /// Where the earliest stop text begins.
    fn first_stop(&self) -> Option<usize> {
        self.stops.iter().filter_map(|s| self.text.find(s.as_str())).min()
    }

    /// How far content can be sent: not the trailing whitespace (it is dropped before a call),
    /// nor a tail that may grow into the opening tag or a stop text.
    fn safe_end(&self) -> usize {
        let mut end = self.text.trim_end().len();
        let mut watch: Vec<String> = self.stops.clone();
        if self.calls {
            watch.extend(OPENERS.iter().map(|o| format!("{o}{{")));
        }
        for pattern in &watch {
            for (cut, _) in pattern.char_indices().skip(1) {
                if self.text.ends_with(&pattern[..cut]) {
                    end = end.min(self.text.len() - cut);
                }
            }
        }
        // From a '{' that may still become a call's head on (with the opener before it).
        if self.calls
            && let Some(brace) = self.text.rfind('{')
            && could_be_head(&self.text[brace..])
        {
            end = end.min(content_end(&self.text[..brace]));
        }
        // The space before a held tail is held with it (dropped if the tail opens a call).
        self.text[..end].trim_end().len().max(self.sent)
    }
}

/// One step of matching a call's head.
#[derive(Clone, Copy)]
enum Skip {
    /// Any whitespace, none included.
    Space,
    /// This text exactly.
    Text(&'static str),
}

/// The head of a call object, `{"name": "` with any whitespace between its parts.
const HEAD: [Skip; 7] =
    [Skip::Text("{"), Skip::Space, Skip::Text("\"name\""), Skip::Space, Skip::Text(":"), Skip::Space, Skip::Text("\"")];

/// How much of `text` the steps match from its start (`None`: it does not match them all).
fn matched(text: &str, steps: &[Skip]) -> Option<usize> {
    partial(text, steps).filter(|&(_, whole)| whole).map(|(n, _)| n)
}

/// How far `text` matches `steps`, and whether all of them matched; `None`: a mismatch.
fn partial(text: &str, steps: &[Skip]) -> Option<(usize, bool)> {
    let mut at = 0;
    for step in steps {
        match step {
            Skip::Space => at += text[at..].len() - text[at..].trim_start().len(),
            Skip::Text(t) => {
                let rest = &text[at..];
                if rest.len() < t.len() {
                    return t.starts_with(rest).then_some((text.len(), false));
                }
                if !rest.starts_with(t) {
                    return None;
                }
                at += t.len();
            }
        }
    }
    Some((at, true))
}

/// The length of the call head `text` begins with, if it does.
fn head_len(text: &str) -> Option<usize> {
    matched(text, &HEAD)
}

/// Where the first call head in `text` begins.
fn find_head(text: &str) -> Option<usize> {
    text.match_indices('{').map(|(i, _)| i).find(|&i| head_len(&text[i..]).is_some())
}

/// Whether `text` (from a '{') may still grow into a call head.
fn could_be_head(text: &str) -> bool {
    partial(text, &HEAD).is_some()
}

/// Where the content before a call ends: without the tag or fence that opens the call, and
/// without the space before it.
fn content_end(before: &str) -> usize {
    let before = before.trim_end();
    OPENERS.iter().find_map(|o| before.strip_suffix(o.trim_end())).unwrap_or(before).trim_end().len()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn feed(stream: &mut ReplyStream, pieces: &[&str]) -> Vec<Delta> {
        pieces.iter().flat_map(|p| stream.push(p)).collect()
    }

    fn content(deltas: &[Delta]) -> String {
        deltas.iter().filter_map(|d| if let Delta::Content(c) = d { Some(c.as_str()) } else { None }).collect()
    }

    fn arguments(deltas: &[Delta]) -> String {
        deltas.iter().filter_map(|d| if let Delta::Arguments(c) = d { Some(c.as_str()) } else { None }).collect()
    }

    #[test]
    fn text_then_a_call_streams_content_a_name_and_argument_fragments() {
        let mut s = ReplyStream::new(true, vec![], "call_1".into());
        let mut deltas = feed(
            &mut s,
            &[
                "I will ",
                "add.\n",
                "<tool",
                "_call>\n",
                "{\"name\": \"add\", \"argu",
                "ments\": {\"a\": 1",
                ", \"b\": {\"c\": 2}",
                "}}",
                "\n</tool_call>",
            ],
        );
        assert_eq!(content(&deltas), "I will add.", "no half tag, no trailing newline");
        assert!(deltas.contains(&Delta::CallStart { id: "call_1".into(), name: "add".into() }));
        let done = s.finish(Ended::Stop);
        deltas.extend(done.deltas.clone());
        assert_eq!(arguments(&deltas), "{\"a\": 1, \"b\": {\"c\": 2}}");
        assert_eq!(done.call.unwrap().arguments, "{\"a\": 1, \"b\": {\"c\": 2}}");
        assert_eq!((done.content.as_deref(), done.finish_reason), (Some("I will add."), "tool_calls"));
    }

    #[test]
    fn a_stop_text_ends_the_content_and_is_not_sent() {
        let mut s = ReplyStream::new(false, vec!["END".into()], "c".into());
        let deltas = feed(&mut s, &["one two E", "N", "D three"]);
        assert_eq!(content(&deltas), "one two ");
        assert!(s.stopped());
        let done = s.finish(Ended::Stop);
        assert_eq!((done.content.as_deref(), done.finish_reason), (Some("one two "), "stop"));
    }

    #[test]
    fn text_that_only_looks_like_a_tag_is_sent_once_it_is_not_one() {
        let mut s = ReplyStream::new(true, vec![], "c".into());
        assert_eq!(content(&feed(&mut s, &["a <tool"])), "a");
        assert_eq!(content(&feed(&mut s, &["box> b"])), " <toolbox> b");
        let done = s.finish(Ended::Length);
        assert_eq!((done.content.as_deref(), done.finish_reason, done.call), (Some("a <toolbox> b"), "length", None));
    }

    #[test]
    fn a_bare_or_fenced_call_is_a_call() {
        let mut s = ReplyStream::new(true, vec![], "c".into());
        feed(&mut s, &["{\"name\": \"add\", \"arguments\": {\"a\": 1}}"]);
        let done = s.finish(Ended::Stop);
        assert_eq!((done.content, done.call.unwrap().arguments), (None, "{\"a\": 1}".to_string()));
        let mut s = ReplyStream::new(true, vec![], "c".into());
        let deltas = feed(&mut s, &["Sure.\n```js", "on\n{\"na", "me\": \"add\", \"arguments\": {}}\n```"]);
        assert_eq!(content(&deltas), "Sure.", "the fence is not content");
        let done = s.finish(Ended::Stop);
        assert_eq!((done.content.as_deref(), done.call.unwrap().arguments), (Some("Sure."), "{}".to_string()));
    }

    #[test]
    fn a_pretty_printed_call_is_a_call_and_its_head_is_held_back() {
        let mut s = ReplyStream::new(true, vec![], "c".into());
        let deltas =
            feed(&mut s, &["```json\n{\n  \"na", "me\": \"add\",\n  \"arguments\": {\n    \"a\": 1\n  }\n}\n```"]);
        assert_eq!(content(&deltas), "");
        let done = s.finish(Ended::Stop);
        assert_eq!(done.call.unwrap().arguments, "{\n    \"a\": 1\n  }");
        let mut s = ReplyStream::new(true, vec![], "c".into());
        assert_eq!(content(&feed(&mut s, &["x = {\"na"])), "x =");
        assert_eq!(content(&feed(&mut s, &["p\": 1}"])), " {\"nap\": 1}", "not a head after all");
    }

    #[test]
    fn a_call_cut_by_the_token_budget_is_no_call() {
        let mut s = ReplyStream::new(true, vec![], "c".into());
        feed(&mut s, &["<tool_call>\n{\"name\": \"add\", \"arguments\": {\"a\": 1"]);
        let done = s.finish(Ended::Length);
        assert_eq!((done.call, done.finish_reason, done.content), (None, "length", None));
    }
}
