//! The questionnaires of a study run through `tandem serve --study`,
//! answered as a participant's tablet would: one-time links made by the
//! operator, each opened and sent once, with the refusals a lab meets.

use serde_json::{Value, json};

use super::support::server::Server;

/// A questionnaire the report test adds to its plan by hand: two items of
/// one construct on a 7-point scale, one of them reverse-coded.
pub const EXTRA: &str = r#"
[[questionnaire]]
id = "extra"
title = "Predictability"
when = "after-block"

[[questionnaire.item]]
id = "predictable"
construct = "predictability"
text = "The robot was hard to predict."
low = "Strongly disagree"
high = "Strongly agree"
min = 1
max = 7
reverse = true

[[questionnaire.item]]
id = "expected"
construct = "predictability"
text = "The robot moved as I expected."
low = "Strongly disagree"
high = "Strongly agree"
min = 1
max = 7
"#;

/// The correction the test makes, and its reason.
pub const CORRECTED: (&str, &str, &str, i64) = ("P02", "hit-it", "trust", 1);
pub const CORRECTION_REASON: &str = "the participant pressed the box beside the one meant";

fn json_of(body: &str) -> Value {
    serde_json::from_str(body).unwrap_or_else(|e| panic!("{e}: {body}"))
}

async fn post(server: &Server, path: &str, token: Option<&str>, body: &Value) -> (u16, Value) {
    let bearer = token.map(|t| format!("Bearer {t}"));
    let mut headers = vec![("Content-Type", "application/json")];
    if let Some(bearer) = &bearer {
        headers.push(("Authorization", bearer));
    }
    let (status, body) = server.http("POST", path, &headers, &body.to_string()).await;
    (status, json_of(&body))
}

/// A link made by the operator: its path.
async fn link(server: &Server, participant: &str, questionnaire: &str, system: Option<&str>) -> String {
    let mut body = json!({"participant": participant, "questionnaire": questionnaire});
    if let Some(system) = system {
        body["system"] = json!(system);
    }
    let (status, issued) = post(server, "/api/study/links", Some(&server.token), &body).await;
    assert_eq!(status, 201, "{issued}");
    issued["path"].as_str().unwrap().to_owned()
}

/// Answers every questionnaire of every participant's every block with
/// values drawn from a fixed sequence (P03 leaves one item out), checks
/// the refusals on the way, and corrects one answer. Returns the entries
/// written.
pub async fn answer_all(server: &Server, participants: &[&str], systems: &[&str]) -> usize {
    let mut draw = 7u64;
    let mut next = |max: i64| {
        draw = draw.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
        1 + ((draw >> 33) as i64 % max)
    };
    let mut entries = 0;
    let mut spent = None;
    for &participant in participants {
        let mut sheets = vec![("presurvey", None)];
        for &system in systems {
            sheets.push(("post", Some(system)));
            sheets.push(("extra", Some(system)));
        }
        for (questionnaire, system) in sheets {
            let path = link(server, participant, questionnaire, system).await;
            let api = path.replacen("/q/", "/api/q/", 1);
            let (status, opened) = server.http("GET", &api, &[], "").await;
            assert_eq!(status, 200, "{opened}");
            let opened = json_of(&opened);
            let mut answers = serde_json::Map::new();
            for item in opened["items"].as_array().unwrap() {
                let id = item["id"].as_str().unwrap();
                if participant == "P03" && id == "efficiency" && system == Some("hit-itvt") {
                    continue;
                }
                answers.insert(id.to_owned(), json!(next(item["max"].as_i64().unwrap())));
            }
            if (participant, questionnaire) == ("P01", "presurvey") {
                // A refused submission spends nothing: the link still takes a good one.
                for (bad, says) in [(json!({"trust": 9}), "1 to 5"), (json!({"speed": 3}), "no item")] {
                    let (status, refused) = post(server, &api, None, &json!({"answers": bad})).await;
                    let message = refused["error"]["message"].as_str().unwrap_or_default();
                    assert!(status == 400 && message.contains(says), "{status} {refused}");
                }
                let (status, page) = server.http("GET", &path, &[], "").await;
                assert!(status == 200 && page.contains("I would trust a robot"), "{status} {page}");
            }
            let (status, sent) = post(server, &api, None, &json!({"answers": answers})).await;
            assert_eq!(status, 200, "{sent}");
            assert_eq!(sent["answered"], answers.len());
            entries += answers.len();
            spent = Some((api, answers));
        }
    }
    let (api, answers) = spent.unwrap();
    let (status, again) = post(server, &api, None, &json!({"answers": answers})).await;
    assert_eq!((status, again["error"]["code"].as_str()), (410, Some("gone")), "a link opens once: {again}");
    let (status, _) = server.http("GET", &api, &[], "").await;
    assert_eq!(status, 410, "a spent link shows nothing");
    let made_up = "/api/q/0123456789abcdef0123456789abcdef";
    let (status, refused) = post(server, made_up, None, &json!({"answers": {"trust": 3}})).await;
    assert_eq!((status, refused["error"]["code"].as_str()), (404, Some("not_found")), "{refused}");
    let (status, page) = server.http("GET", "/q/0123456789abcdef0123456789abcdef", &[], "").await;
    assert!(status == 404 && page.contains("no questionnaire link"), "{status} {page}");

    let (participant, system, item, value) = CORRECTED;
    let duplicate = json!({"participant": participant, "questionnaire": "post", "system": system});
    let (status, refused) = post(server, "/api/study/links", Some(&server.token), &duplicate).await;
    assert!(status == 400 && refused["error"]["message"].as_str().unwrap().contains("already"), "{refused}");
    let (status, _) = post(server, "/api/study/links", None, &duplicate).await;
    assert_eq!(status, 403, "only an operator makes links");
    let off_scale = json!({"participant": participant, "questionnaire": "post", "system": system,
                           "item": item, "value": 6, "reason": CORRECTION_REASON});
    let (status, refused) = post(server, "/api/study/answers", Some(&server.token), &off_scale).await;
    assert!(status == 400 && refused["error"]["message"].as_str().unwrap().contains("1 to 5"), "{refused}");
    let correction = json!({"participant": participant, "questionnaire": "post", "system": system,
                            "item": item, "value": value, "reason": CORRECTION_REASON});
    let (status, _) = post(server, "/api/study/answers", None, &correction).await;
    assert_eq!(status, 403, "only an operator corrects an answer");
    let (status, corrected) = post(server, "/api/study/answers", Some(&server.token), &correction).await;
    assert_eq!(status, 200, "{corrected}");

    let (status, refused) = post(
        server,
        "/api/study/links",
        Some(&server.token),
        &json!({
        "participant": "P01", "questionnaire": "extra"}),
    )
    .await;
    assert!(status == 400 && refused["error"]["message"].as_str().unwrap().contains("say which system"), "{refused}");
    entries + 1
}
