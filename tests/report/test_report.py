"""The episode report: a page for a person whose every image loads in a real browser (headless
Chromium, Debian's `chromium` package), and the episode's MP4."""
import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from jaxplore.report import episode as report
from jaxplore.report import video
from jaxplore.scenes import generate

CHROMIUM_FLAGS = ("--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update",
                  "--disable-sync")

# Appended to a copy of the page: once it has loaded, records which images failed and what
# the video element made of its file, in an attribute that --dump-dom prints.
CHECK_JS = """<script>
window.addEventListener('load', function () {
  var imgs = Array.prototype.slice.call(document.images);
  var bad = imgs.filter(function (i) { return !(i.complete && i.naturalWidth > 0); })
                .map(function (i) { return i.getAttribute('src'); });
  function finish(v) {
    document.body.setAttribute('data-check', JSON.stringify({images: imgs.length, bad: bad,
                                                               video: v}));
  }
  var v = document.querySelector('video');
  if (!v) { finish(null); return; }
  function meta() { finish({ready: v.readyState, width: v.videoWidth, height: v.videoHeight,
                            duration: v.duration}); }
  if (v.readyState >= 1) { meta(); return; }
  v.addEventListener('loadedmetadata', meta);
  v.addEventListener('error', function () { finish({error: v.error ? v.error.code : -1}); });
  v.load();
});
</script>"""


def chromium() -> str:
  path = shutil.which("chromium") or shutil.which("chromium-browser")
  if path is None:
    pytest.fail("headless Chromium is needed: `apt-get install -y chromium` (Debian's package; "
                ".ci/run installs it)")
  return path


def browser_check(page: str, tmp_path) -> dict:
  """Loads `page` (with CHECK_JS appended, in its own folder) in headless Chromium; returns
  the check's JSON."""
  check = os.path.join(os.path.dirname(page), "_check.html")
  with open(page) as f:
    text = f.read()
  with open(check, "w") as f:
    f.write(text.replace("</body>", CHECK_JS + "</body>"))
  cmd = [chromium(), *CHROMIUM_FLAGS, f"--user-data-dir={tmp_path / 'chromium-profile'}",
         "--allow-file-access-from-files", "--autoplay-policy=no-user-gesture-required",
         "--virtual-time-budget=15000", "--dump-dom", "file://" + os.path.abspath(check)]
  proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
  m = re.search(r'data-check="([^"]*)"', proc.stdout)
  assert m, f"the check did not run; chromium stderr:\n{proc.stderr[-2000:]}"
  return json.loads(m.group(1).replace("&quot;", '"'))


def fake_episode(steps=12, side=32, seed=0):
  """A real apartment with a short made-up walk from its first start pose, views of plain
  colours and two captions."""
  rng = np.random.default_rng(seed)
  scene = generate.generate_scene("small", "val", 0)
  start = np.asarray(scene.start_pose[0], np.float32)
  poses = np.repeat(start[None], steps + 1, 0)
  poses[:, 0] += np.linspace(0.0, 0.8, steps + 1)
  poses[:, 2] += np.linspace(0.0, 0.5, steps + 1)
  views = np.zeros((steps + 1, side, side, 3), np.uint8)
  views[:] = rng.integers(0, 255, (steps + 1, 1, 1, 3), dtype=np.uint8)   # one colour each
  captions = [dict(step=3, caption="a view of a bedroom with a white bed", pose=poses[3],
                   rgb=views[3], nouns=["bedroom", "bed"], clip_s=1.71),
              dict(step=9, caption="a kitchen with a fridge & an <oven>", pose=poses[9],
                   rgb=views[9], nouns=["kitchen", "fridge", "oven"], clip_s=1.52)]
  frames = [dict(step=0, rgb=views[0], depth=np.full((side, side), 2.0, np.float32),
                 category=np.zeros((side, side), np.int32))]
  summary = dict(scene="small/val/0", agent="scripted depth explorer", rooms=["bedroom"],
                 steps=steps, collisions=0, area_seen_m2=3.2, area_seen_percent=5.1,
                 apartment_area_m2=62.0, path_length_m=0.8, speaker="novelty",
                 captioner="weights/captioner", captions_spoken=2, Loq_percent=16.67,
                 Cov=0.5, Div=0.25, **{"CLIP-S": 1.615, "ED-S": 0.0123},
                 landmarks_named=["bed", "bedroom", "fridge", "kitchen", "oven"],
                 landmarks_total=20)
  return scene, poses, views, captions, frames, summary


def test_report_page_order_and_every_image_loads_in_chromium(tmp_path):
  scene, poses, views, captions, frames, summary = fake_episode()
  out = str(tmp_path / "report")
  os.makedirs(out)
  m = 64                                        # a small global map: free square, wall ring
  gt = np.zeros((m, m), np.uint8)
  gt[16:48, 16:48] = 2
  gt[18:46, 18:46] = 1
  pred = np.zeros((m, m, 2), np.float32)
  pred[16:48, 16:48, 1] = 1.0
  pred[..., 0] = gt == 2
  local = poses - poses[:1]
  section = report.mapping_section(out, pred, gt, {"true": local, "estimate": local * 1.1},
                                   0.05, dict(summary, map_iou=0.9))
  page = report.write_report(out, scene, summary, poses, np.linspace(0, 3.2, len(poses) - 1),
                             frames, 10.0, extra_sections=[section], captions=captions,
                             views=views, fps=5)
  text = open(page).read()
  # Summary first, pictures next, the full table last.
  i_summary, i_img = text.index("What was explored"), text.index("<img")
  i_table = text.index("All metrics")
  assert i_summary < text.index("What was said.") < i_img < i_table
  assert text.index("<video") < i_table and "episode.mp4" in text
  # Captions are escaped, numbered, and shown with their step and nouns.
  assert "a kitchen with a fridge &amp; an &lt;oven&gt;" in text and "<oven>" not in text
  assert "<b>2.</b> step 9" in text and "names kitchen, fridge, oven" in text
  assert json.load(open(os.path.join(out, "episode.json")))["ED-S"] == 0.0123
  result = browser_check(page, tmp_path)
  srcs = re.findall(r'<img src="([^"]+)"', text)
  assert result["images"] == len(srcs) == 8, result     # maps, trajectories, map of captions,
  # two captions' views, floor plan, area curve, one frame strip
  assert result["bad"] == [], result
  v = result["video"]
  assert v and "error" not in v, result
  assert v["width"] == 512 and v["height"] == 312          # view 256 | map 256, caption bar
  assert v["duration"] == pytest.approx(len(poses) / 5, abs=0.25)


def test_the_browser_check_sees_a_broken_image(tmp_path):
  """The check itself: a page with one missing picture reports exactly that one."""
  d = tmp_path / "page"
  d.mkdir()
  from PIL import Image
  Image.new("RGB", (8, 8), (255, 0, 0)).save(d / "ok.png")
  page = d / "p.html"
  page.write_text('<!doctype html><html><body><img src="ok.png"><img src="missing.png">'
                  "</body></html>")
  result = browser_check(str(page), tmp_path)
  assert result == {"images": 2, "bad": ["missing.png"], "video": None}


def test_video_frames_show_the_view_the_map_and_the_caption(tmp_path):
  import imageio_ffmpeg
  scene, poses, views, captions, _, _ = fake_episode(steps=10, side=16)
  path = video.write_video(str(tmp_path / "e.mp4"), video.apartment_image(scene), poses, views,
                           captions, fps=4)
  reader = imageio_ffmpeg.read_frames(path)
  meta = next(reader)
  frames = [np.frombuffer(f, np.uint8).reshape(meta["size"][1], meta["size"][0], 3)
            for f in reader]
  assert len(frames) == len(views) and meta["size"] == (512, 312)
  for t in (0, 5):
    # The view's plain colour fills the left panel (H.264 is lossy: a few levels off).
    centre = frames[t][64:192, 64:192].reshape(-1, 3).mean(0)
    assert np.abs(centre - views[t][0, 0]).max() < 12, t
  # Before the first caption the bar is silent; after step 3 it shows caption 1 in yellow.
  bar = lambda f: f[256:, :, :]
  yellow = lambda f: ((bar(f)[..., 0] > 200) & (bar(f)[..., 1] > 150) & (bar(f)[..., 2] < 90)).sum()
  assert yellow(frames[2]) == 0 and yellow(frames[3]) > 50
  # The map panel is the right half: it holds the apartment's room colours.
  assert frames[0][:, 256:].std() > 10


def test_apartment_image_puts_the_start_pose_inside_a_room(tmp_path):
  scene = generate.generate_scene("small", "val", 0)
  apt = video.apartment_image(scene)
  col, row = apt.to_pixels(np.asarray(scene.start_pose[0][:2]))
  h, w = apt.rgb.shape[:2]
  assert 0 <= col < w and 0 <= row < h
  pixel = tuple(int(v) for v in apt.rgb[int(row), int(col)])
  assert pixel not in (video.OUTSIDE, video.OBSTACLE)       # a room's floor colour


def test_repeated_captions_share_one_number():
  caps = [dict(step=s, caption=t) for s, t in ((1, "a"), (2, "a"), (3, "b"), (7, "a"))]
  entries = report.number_captions(caps)
  assert [c["number"] for c in caps] == [1, 1, 2, 3]
  assert [(e["caption"], e["steps"]) for e in entries] == [("a", [1, 2]), ("b", [3]),
                                                           ("a", [7])]
  assert report._steps_text([4, 5, 6]) == "steps 4–6 (3×)" and report._steps_text([9]) == "step 9"
