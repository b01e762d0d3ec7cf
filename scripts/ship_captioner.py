"""Ships a trained captioner and its CLIP as one self-contained folder (weights/captioner/).

  python scripts/ship_captioner.py --captioner runs/captioner-cpu --clip runs/clip-cpu \
      --command "bash scripts/train_cpu_captioner.sh"
  # on the GPU (scripts/gpu_captioner.sh): a folder + its tar in parts of <= 15 MB
  python scripts/ship_captioner.py --captioner R/captioner --clip R/clip --out S/captioner \
      --command "..." --device "gpu:NVIDIA H100 80GB HBM3" --tar $OUT/captioner.tar
  # here, after the device run: reassemble, check and install; then, once the --no-coco
  # evaluations are rescored with Java, put their COCO metrics in the manifest
  python scripts/ship_captioner.py --unpack DIR_WITH_PARTS --out weights/captioner
  python scripts/ship_captioner.py --refresh weights/captioner --evals DIR_WITH_EVAL_JSONS

The folder: the captioner's latest checkpoint with its parameters only (no optimiser state:
a third of the bytes) in `checkpoints/<step>`, its `tokenizer/`, the CLIP the same way in
`clip/`, and MANIFEST.json + README.md. The captioner's sidecar names its CLIP as "clip"
(relative: `caption.load.clip_workdir_of`), so the folder works from any working directory
and any clone. MANIFEST.json: the command, the commit, the device, the steps, the CLIP's val
metrics, every `eval-*.json` of the captioner (metrics and grounding, rows left out) and the
Table 2 row of its test evaluation (`scripts/table2.py`). Each file must stay <= 16 MB
(orbax writes arrays in 8 MB files); `--tar` also writes the folder as `<tar>.part-NN` of at
most 15 MB each (what a device call can return) and `--unpack` joins them again.
"""
import argparse
import glob
import io
import json
import os
import shutil
import sys
import tarfile

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

PART_BYTES = 15 * 2**20


def _latest(workdir: str) -> int:
  from jaxplore import checkpoint
  ckpt = checkpoint.Checkpointer(workdir, create=False)
  try:
    return ckpt.resolve(None)
  finally:
    ckpt.close()


def _save_params(src: str, dst: str, keys: tuple[str, ...], sidecar_update: dict) -> int:
  """Copies the latest checkpoint of `src` to `dst` keeping only the state's `keys`."""
  from jaxplore import checkpoint
  step = _latest(src)
  ckpt = checkpoint.Checkpointer(src, create=False)
  try:
    raw = ckpt.restore_raw(step)
    side = ckpt.read_sidecar(step)
  finally:
    ckpt.close()
  state = checkpoint.nest({p: v for p, v in raw.items() if p.split("/")[0] in keys})
  out = checkpoint.Checkpointer(dst, max_to_keep=None)
  try:
    out.save(step, state, {**side, **sidecar_update})
  finally:
    out.close()
  shutil.copytree(os.path.join(src, side.get("tokenizer", "tokenizer")),
                  os.path.join(dst, side.get("tokenizer", "tokenizer")))
  return step


def _evals(captioner: str) -> dict:
  """{name: evaluation without its rows} of every eval-*.json in `captioner`; a rescored
  evaluation replaces its `-nococo` form."""
  out = {}
  paths = sorted(glob.glob(os.path.join(captioner, "eval-*.json")))
  names = {os.path.basename(p)[:-5] for p in paths}
  for path in paths:
    name = os.path.basename(path)[:-5]
    if name.endswith("-nococo") and name[:-len("-nococo")] in names:
      continue
    with open(path) as f:
      e = json.load(f)
    doc = {k: v for k, v in e.items() if k not in ("captions", "per_image")}
    if isinstance(doc.get("grounding"), dict):
      doc["grounding"] = {k: v for k, v in doc["grounding"].items() if k != "rows"}
    out[name] = doc
  return out


def _clip_val(clip: str) -> dict:
  out = {}
  path = os.path.join(clip, "metrics.jsonl")
  if os.path.exists(path):
    with open(path) as f:
      for line in f:
        row = json.loads(line)
        out.update({k: v for k, v in row.items() if k.startswith("val/")})
  return out


def _table2_rows(evals: dict, side: dict, name: str) -> list[dict]:
  """A Table 2 row (`scripts/table2.py`) per test evaluation (one per family)."""
  import table2
  return [dict(table2.row_of(f"{name} ({key})", e, side, int(e.get("beam", 3))),
               evaluation=key)
          for key, e in sorted(evals.items()) if key.startswith("eval-test")]


def _readme(m: dict) -> str:
  cap, clip = m["captioner_config"], m["clip_config"]
  v = clip["vision"]
  lines = [
      "# Shipped captioner", "",
      f"A CLIP and a captioner trained with `{m['command']}` on {m['device']} at commit "
      f"{m['commit']}; MANIFEST.json holds every number below and the full evaluations.", "",
      "| part | details |", "|---|---|",
      f"| data | {m['data']} |",
      f"| CLIP | ViT {v['num_layers']} layers, {v['hidden_size']} wide, patch "
      f"{v['patch_size']} at {v['image_size']}x{v['image_size']}; step {m['clip_step']} |",
      f"| captioner | {cap['kind']} features, {cap['dec_layers']} decoder / "
      f"{cap['enc_layers']} encoder layers, d {cap['d_model']}, {cap['num_heads']} heads; "
      f"step {m['captioner_step']} ({m['phase']}) |", "",
      "| evaluation | views | CIDEr-D | precision | recall | room acc | CHAIRi | CHAIRs | "
      "blind precision | blind CHAIRs | CLIP-S margin |",
      "|---|---|---|---|---|---|---|---|---|---|---|"]
  pct = lambda x: "n/a" if x is None else f"{100 * x:.1f}"  # noqa: E731
  for name, e in m["captioner_eval"].items():
    g = e.get("grounding") or {}
    if not g.get("computed"):
      continue
    c, b = g["captions"], g["blind"]
    cider = e["metrics"].get("CIDEr-D")
    cider = g.get("CIDEr-D") if cider is None else cider
    lines.append(f"| {name} | {e.get('images')} | {pct(cider)} | {pct(c['precision'])} | "
                 f"{pct(c['recall'])} | {pct(c['room_accuracy'])} | {pct(c['CHAIRi'])} | "
                 f"{pct(c['CHAIRs'])} | {pct(b['precision'])} | {pct(b['CHAIRs'])} | "
                 f"{g['CLIP-S margin']:+.3f} |")
  lines += ["", "Grounding (`jaxplore.eval.grounding`): precision = named objects that are in "
            "view, recall = objects covering >= 10 % of the view that are named, CHAIRi/s "
            "= hallucinated mentions / captions with one (Rohrbach et al. 2018); blind = each "
            "view scored with the caption of another apartment's view. CIDEr-D is "
            "pycocoevalcap's where the evaluation was rescored with Java, else the same "
            "scorer on `caption.cider.coco_tokenize` tokens.", "",
            "Reproduce: " + f"`{m['command']}`; evaluate with `jaxplore evaluate captioner "
            "--checkpoint weights/captioner --data DIR`."]
  g = m.get("grounded")
  if g:
    lines += ["", f"Grounded decoding (`jaxplore.caption.grounded`): `jaxplore explore` and the "
              f"episode evaluation decode constrained to the objects the CLIP's object head "
              f"gives p >= {g['threshold']}, then keep the candidate the captioner scores "
              f"best (MANIFEST.json \"grounded\"; {g.get('chosen_by')}). The "
              f"`-grounded{g['threshold']:g}` rows above are those decodings; `jaxplore "
              f"evaluate captioner --grounded {g['threshold']:g}` reproduces them, and without "
              "the flag it decodes plainly (Table 2's rows)."]
  return "\n".join(lines) + "\n"


def ship(captioner: str, clip: str, out: str, command: str, device: str) -> dict:
  """Writes the shipped folder `out` (replaced if present); returns the manifest."""
  from jaxplore import checkpoint
  from jaxplore.bench import common as bench_common
  from jaxplore.caption.load import SHIPPED_CLIP_DIR, load_captioner, load_clip

  cap = load_captioner(captioner)          # refuses a broken run before anything is written
  clip_loaded = load_clip(clip)
  if os.path.exists(out):
    shutil.rmtree(out)
  cap_step = _save_params(captioner, out, ("params",), {"clip_workdir": SHIPPED_CLIP_DIR})
  clip_step = _save_params(clip, os.path.join(out, SHIPPED_CLIP_DIR), ("params", "rest"), {})
  evals = _evals(captioner)
  side = cap.sidecar
  d = (side.get("config") or {}).get("data", {})
  data = (f"{d.get('train_count')} train / {d.get('val_count')} val described views, family "
          f"{d.get('family')}, {d.get('size')}x{d.get('size')}, {d.get('views_per_scene', 8)} "
          "per apartment (`jaxplore data views`)")
  manifest = dict(
      command=command, commit=bench_common.commit(), device=device,
      captioner_step=int(cap_step), clip_step=int(clip_step), phase=side.get("phase"),
      data=data, captioner_config=checkpoint.config_to_json(cap.config),
      clip_config=checkpoint.config_to_json(clip_loaded.config), clip_val=_clip_val(clip),
      captioner_eval=evals, table2_rows=_table2_rows(evals, side, "shipped"))
  _write_manifest(out, manifest)
  big = checkpoint.files_over_limit(out)
  if big:
    raise SystemExit(f"over the 16 MB a shipped file may weigh: {', '.join(big)}; lower "
                     "checkpoint.DATA_FILE_BYTES or ship a smaller model")
  load_captioner(out)                      # the shipped folder loads alone
  return manifest


def _write_manifest(out: str, manifest: dict) -> None:
  with open(os.path.join(out, "MANIFEST.json"), "w") as f:
    json.dump(manifest, f, indent=2)
  with open(os.path.join(out, "README.md"), "w") as f:
    f.write(_readme(manifest))


def refresh(folder: str, evals_dir: str, grounded: dict | None = None) -> dict:
  """Rewrites MANIFEST.json and README.md of a shipped folder with the eval-*.json of
  `evals_dir` (e.g. rescored with Java after a device run, or grounded decodings), added to
  the evaluations it holds (same name: replaced); the weights are untouched.

  grounded: {"threshold": T, ...}, the grounded-decoding threshold the main job uses
  (`caption.live.manifest_grounded`), with how it was chosen.
  """
  from jaxplore.caption.load import load_captioner
  with open(os.path.join(folder, "MANIFEST.json")) as f:
    manifest = json.load(f)
  evals = _evals(evals_dir)
  if not evals:
    raise SystemExit(f"no eval-*.json in {evals_dir}")
  manifest["captioner_eval"] = {**manifest.get("captioner_eval", {}), **evals}
  evals = manifest["captioner_eval"]
  if grounded is not None:
    manifest["grounded"] = grounded
  manifest["table2_rows"] = _table2_rows(evals, load_captioner(folder).sidecar, "shipped")
  _write_manifest(folder, manifest)
  return manifest


def pack(folder: str, tar_path: str) -> list[str]:
  """Writes `folder` as a tar in parts `<tar_path>.part-NN` of <= PART_BYTES; their paths."""
  buf = io.BytesIO()
  with tarfile.open(fileobj=buf, mode="w") as t:
    t.add(folder, arcname=os.path.basename(os.path.normpath(folder)))
  data = buf.getvalue()
  os.makedirs(os.path.dirname(os.path.abspath(tar_path)), exist_ok=True)
  paths = []
  for k in range(0, max(1, len(data)), PART_BYTES):
    path = f"{tar_path}.part-{k // PART_BYTES:02d}"
    with open(path, "wb") as f:
      f.write(data[k:k + PART_BYTES])
    paths.append(path)
  return paths


def unpack(parts_dir: str, out: str) -> str:
  """Joins `*.tar.part-NN` under parts_dir, extracts the folder to `out` (replaced) and
  checks that it loads (captioner, CLIP, sizes); returns `out`."""
  from jaxplore.caption.load import clip_workdir_of, load_captioner, load_clip
  parts = sorted(glob.glob(os.path.join(parts_dir, "*.tar.part-*")))
  if not parts:
    raise SystemExit(f"no *.tar.part-NN files in {parts_dir}")
  data = b"".join(open(p, "rb").read() for p in parts)
  tmp = out.rstrip("/") + ".unpack"
  if os.path.exists(tmp):
    shutil.rmtree(tmp)
  with tarfile.open(fileobj=io.BytesIO(data)) as t:
    t.extractall(tmp, filter="data")
  (inner,) = os.listdir(tmp)
  cap = load_captioner(os.path.join(tmp, inner))
  load_clip(clip_workdir_of(os.path.join(tmp, inner), cap.sidecar))
  if os.path.exists(out):
    shutil.rmtree(out)
  shutil.move(os.path.join(tmp, inner), out)
  shutil.rmtree(tmp)
  return out


def main():
  p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  p.add_argument("--captioner", help="a `jaxplore train captioner` workdir")
  p.add_argument("--clip", help="its CLIP's workdir (default: the sidecar's clip_workdir)")
  p.add_argument("--command", default="", help="the command that trained them")
  p.add_argument("--device", default="cpu (2 cores)", help="where they trained")
  p.add_argument("--out", default="weights/captioner")
  p.add_argument("--tar", default=None, help="also write the folder as <TAR>.part-NN")
  p.add_argument("--unpack", default=None, metavar="DIR",
                 help="join DIR/*.tar.part-NN into --out instead (after a device run)")
  p.add_argument("--refresh", default=None, metavar="FOLDER",
                 help="rewrite FOLDER's MANIFEST.json/README.md from --evals DIR's eval-*.json")
  p.add_argument("--evals", default=None, metavar="DIR", help="with --refresh")
  p.add_argument("--grounded", type=float, default=None, metavar="T",
                 help="with --refresh: the grounded-decoding threshold to ship")
  p.add_argument("--grounded-note", default="",
                 help="with --grounded: how T was chosen (kept in the manifest)")
  a = p.parse_args()
  if a.unpack:
    print(unpack(a.unpack, a.out))
    return
  if a.refresh:
    if not a.evals:
      p.error("--refresh needs --evals DIR")
    grounded = (None if a.grounded is None else
                {"threshold": a.grounded, "chosen_by": a.grounded_note})
    print(json.dumps(refresh(a.refresh, a.evals, grounded)["table2_rows"], indent=2))
    return
  if not a.captioner:
    p.error("--captioner is required (or --unpack DIR)")
  clip = a.clip
  if clip is None:
    from jaxplore.caption.load import clip_workdir_of, load_captioner
    clip = clip_workdir_of(a.captioner, load_captioner(a.captioner).sidecar)
  manifest = ship(a.captioner, clip, a.out, a.command, a.device)
  if a.tar:
    for path in pack(a.out, a.tar):
      print(path, os.path.getsize(path))
  print(json.dumps({k: manifest[k] for k in ("commit", "captioner_step", "clip_step",
                                             "table2_rows")}, indent=2))


if __name__ == "__main__":
  main()
