"""Draws Foxglove's view of a recorded session, as an independent reader
sees it: the `/foxglove/scene` message with the fused wrist in it (the last
such; else the last one) and the `/foxglove/regions` message in force then,
decoded with the descriptors the file carries (`mcap-protobuf-support`),
seen from above (x right, y up) and from the side (x right, z up), on a
10 cm grid, as an SVG a browser turns into the test's screenshot.

Prints, as JSON, what it drew (the log time; per entity, its primitives'
centres and colours; the arm's points) beside what the session's own
channels say at that moment (`/tandem/end_effector`, the config's
regions), for the test to hold one against the other.

Usage: render_scene.py SESSION.mcap OUT.svg
"""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

WIDTH, HEIGHT, SCALE = 900, 480, 300  # px, px, px per m


def rgba(color):
    r, g, b = (round(255 * c) for c in (color.r, color.g, color.b))
    return f"rgba({r},{g},{b},{color.a:.2f})"


def xyz(p):
    return [p.x, p.y, p.z]


def read(path):
    scenes, regions, tools, config = [], [], {}, None
    decoders = {}
    with open(path, "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            topic = channel.topic
            if topic in ("/foxglove/scene", "/foxglove/regions"):
                if schema.id not in decoders:
                    decoders[schema.id] = DecoderFactory().decoder_for("protobuf", schema)
                update = decoders[schema.id](message.data)
                (scenes if topic == "/foxglove/scene" else regions).append((message.log_time, update))
            elif topic == "/tandem/end_effector":
                tools[message.log_time] = json.loads(message.data)["position"]
            elif topic == "/tandem/config":
                config = json.loads(message.data)
    return scenes, regions, tools, config


def main(path, out):
    scenes, regions, tools, config = read(path)
    with_wrist = [s for s in scenes if any(e.id == "wrist" and e.spheres for e in s[1].entities)]
    at, scene = (with_wrist or scenes)[-1]
    shaded = [r for r in regions if r[0] <= at]
    entities = list(scene.entities) + (list(shaded[-1][1].entities) if shaded else [])

    # Two views side by side, x from -0.5 to 1 m: (x, y) from above, y
    # from -0.7 to 0.7 m; (x, z) from the side, z from -0.1 to 1.2 m.
    views = [("from above (x right, y up)", 0, 1, 180, 260), ("from the side (x right, z up)", 0, 2, 630, 420)]
    svg = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{WIDTH}" height="{HEIGHT}" '
           f'font-family="sans-serif" font-size="12"><rect width="100%" height="100%" fill="white"/>']
    drawn = []
    for title, a, b, cx, cy in views:
        px = lambda p: (cx + SCALE * p[a], cy - SCALE * p[b])  # noqa: E731
        left, right = cx - SCALE / 2, cx + SCALE
        for k in range(-5, 11):
            x = cx + k * SCALE / 10
            svg.append(f'<line x1="{x}" y1="50" x2="{x}" y2="{HEIGHT - 10}" stroke="#eee"/>')
        for k in range(-14, 15):
            y = cy + k * SCALE / 10
            if 50 <= y <= HEIGHT - 10:
                svg.append(f'<line x1="{left}" y1="{y}" x2="{right}" y2="{y}" stroke="#eee"/>')
        svg.append(f'<line x1="{cx}" y1="50" x2="{cx}" y2="{HEIGHT - 10}" stroke="#bbb"/>')
        svg.append(f'<line x1="{left}" y1="{cy}" x2="{right}" y2="{cy}" stroke="#bbb"/>')
        svg.append(f'<text x="{left}" y="30">{title}; grid 10 cm</text>')
        for e in entities:
            for cube in e.cubes:
                c, s = xyz(cube.pose.position), xyz(cube.size)
                x, y = px([c[0] - s[0] / 2, c[1] - s[1] / 2, c[2] - s[2] / 2])
                w, h = SCALE * s[a], SCALE * s[b]
                svg.append(f'<rect x="{x}" y="{y - h}" width="{w}" height="{h}" fill="{rgba(cube.color)}" '
                           'stroke="#555"/>')
            for text in e.texts:
                x, y = px(xyz(text.pose.position))
                svg.append(f'<text x="{x}" y="{y}" text-anchor="middle">{text.text}</text>')
            for line in e.lines:
                points = " ".join("%.1f,%.1f" % px(xyz(p)) for p in line.points)
                width = max(2.0, SCALE * line.thickness)
                svg.append(f'<polyline points="{points}" fill="none" stroke="{rgba(line.color)}" '
                           f'stroke-width="{width}" stroke-linejoin="round"/>')
            for sphere in e.spheres:
                x, y = px(xyz(sphere.pose.position))
                r = max(2.0, SCALE * sphere.size.x / 2)
                svg.append(f'<circle cx="{x}" cy="{y}" r="{r}" fill="{rgba(sphere.color)}" stroke="#333"/>')
    svg.append("</svg>")
    with open(out, "w") as f:
        f.write("\n".join(svg))

    for e in entities:
        drawn.append({
            "id": e.id,
            "frame_id": e.frame_id,
            "lines": [[xyz(p) for p in line.points] for line in e.lines],
            "spheres": [{"at": xyz(s.pose.position), "diameter": s.size.x, "color": rgba(s.color)} for s in e.spheres],
            "cubes": [{"at": xyz(c.pose.position), "size": xyz(c.size), "color": rgba(c.color)} for c in e.cubes],
            "texts": [t.text for t in e.texts],
        })
    print(json.dumps({
        "log_time": at,
        "entities": drawn,
        "end_effector": tools.get(at),
        "regions": [{"name": r["name"], "center": r["center"]} for r in config["workcell"]["region"]],
    }))


if __name__ == "__main__":
    main(*sys.argv[1:])
