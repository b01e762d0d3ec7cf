"""Reading a COCO-format caption folder.

Layout (what the simulator writes)::

  DIR/images/*.png
  DIR/captions.json   {"images": [{"id", "file_name"}], "annotations": [{"image_id", "caption"}]}

`file_name` is relative to ``DIR/images`` (a leading ``images/`` is also accepted).
"""
from __future__ import annotations

import dataclasses
import json
import os

import numpy as np

# CLIP's RGB normalisation (Radford et al. 2021); our CLIP is trained from scratch, but keeping
# the constants makes a loaded HF checkpoint see inputs in the range it was trained on.
CLIP_MEAN = np.array([0.48145466, 0.4578275, 0.40821073], np.float32)
CLIP_STD = np.array([0.26862954, 0.26130258, 0.27577711], np.float32)


@dataclasses.dataclass(frozen=True)
class CaptionDataset:
  """A COCO-format caption set held on the host.

  Attributes:
    root: the folder.
    image_ids: [N] int image ids, in file order.
    image_paths: N absolute paths to the PNGs.
    captions: N lists of reference caption strings (5 each for our renders).
  """
  root: str
  image_ids: list[int]
  image_paths: list[str]
  captions: list[list[str]]

  def __len__(self) -> int:
    return len(self.image_ids)

  def references(self) -> dict[int, list[str]]:
    """{image_id: [reference captions]}, the `gts` of the COCO scorers."""
    return dict(zip(self.image_ids, self.captions))


class CaptionFolderError(FileNotFoundError, ValueError):
  """A caption folder without (a readable) captions.json, or one whose images are missing.

  A ValueError too, so the CLI reports it as one line naming the path and the fix.
  """

  def __init__(self, message: str):
    super().__init__(2, message)   # ENOENT

  def __str__(self) -> str:
    return self.strerror


_FOLDER_FIX = ("pass a COCO-format caption folder (images/ + captions.json), or make one with "
               "`jaxplore data views --split SPLIT --count N --out DIR`")


def read_captions_json(root: str) -> dict:
  """``root/captions.json`` as a dict with "images" and "annotations" lists.

  Raises:
    CaptionFolderError: no such file, not JSON, or without those lists (naming the fix).
  """
  path = os.path.join(root, "captions.json")
  if not os.path.isfile(path):
    what = "no such folder" if not os.path.isdir(root) else "no captions.json in it"
    raise CaptionFolderError(f"{root}: {what}. Fix: {_FOLDER_FIX}")
  try:
    with open(path) as f:
      meta = json.load(f)
  except (json.JSONDecodeError, UnicodeDecodeError) as err:
    raise CaptionFolderError(f"{path} is not JSON ({err}): it is damaged. Fix: delete the "
                             f"folder and generate it again, or {_FOLDER_FIX}") from None
  if not (isinstance(meta, dict) and isinstance(meta.get("images"), list)
          and isinstance(meta.get("annotations"), list)):
    raise CaptionFolderError(f"{path} has no 'images' and 'annotations' lists: not a "
                             f"COCO-format caption file. Fix: {_FOLDER_FIX}")
  return meta


def load_caption_folder(root: str) -> CaptionDataset:
  """Reads ``root/captions.json``; images without any caption are dropped.

  Raises:
    CaptionFolderError (a FileNotFoundError and a ValueError): captions.json is missing or
      unreadable, or a referenced image is missing; one line naming the path and the fix.
  """
  meta = read_captions_json(root)
  caps: dict[int, list[str]] = {}
  try:
    for ann in meta["annotations"]:
      caps.setdefault(int(ann["image_id"]), []).append(str(ann["caption"]))
  except (KeyError, TypeError, ValueError) as err:
    raise CaptionFolderError(f"{root}/captions.json has an annotation without an image_id "
                             f"and a caption ({err!r}). Fix: {_FOLDER_FIX}") from None
  ids, paths, refs = [], [], []
  for im in meta["images"]:
    iid = int(im["id"])
    if iid not in caps:
      continue
    name = im["file_name"]
    if name.startswith("images/"):
      name = name[len("images/"):]
    path = os.path.join(root, "images", name)
    if not os.path.exists(path):
      raise CaptionFolderError(f"{path} is listed in {root}/captions.json but missing. Fix: "
                               "restore the images/ folder, or generate the folder again")
    ids.append(iid)
    paths.append(os.path.abspath(path))
    refs.append(caps[iid])
  return CaptionDataset(root=root, image_ids=ids, image_paths=paths, captions=refs)


def load_images(paths: list[str], size: int = 224, normalize: bool = True) -> np.ndarray:
  """Loads PNGs as a float32 batch.

  Args:
    paths: B image paths.
    size: output side in pixels (bicubic resize when the file differs).
    normalize: apply CLIP's mean/std; otherwise values are in [0, 1].

  Returns:
    float32 [B, size, size, 3] (NHWC, the layout of our Flax convolutions).
  """
  from PIL import Image  # host-only dependency; keep it out of the jitted modules' imports

  out = np.empty((len(paths), size, size, 3), np.float32)
  for i, p in enumerate(paths):
    im = Image.open(p).convert("RGB")
    if im.size != (size, size):
      im = im.resize((size, size), Image.BICUBIC)
    out[i] = np.asarray(im, np.float32) / 255.0
  if normalize:
    out = (out - CLIP_MEAN) / CLIP_STD
  return out


def write_caption_folder(root: str, images: np.ndarray, captions: list[list[str]]) -> None:
  """Writes a COCO-format folder (used by tests to make tiny synthetic sets).

  Args:
    root: output folder (created).
    images: uint8 [N, H, W, 3].
    captions: N lists of caption strings.
  """
  from PIL import Image

  os.makedirs(os.path.join(root, "images"), exist_ok=True)
  meta = {"images": [], "annotations": []}
  ann_id = 0
  for i, (im, caps) in enumerate(zip(images, captions)):
    name = f"{i:06d}.png"
    Image.fromarray(np.asarray(im, np.uint8)).save(os.path.join(root, "images", name))
    meta["images"].append({"id": i, "file_name": name})
    for c in caps:
      meta["annotations"].append({"id": ann_id, "image_id": i, "caption": c})
      ann_id += 1
  with open(os.path.join(root, "captions.json"), "w") as f:
    json.dump(meta, f)


def load_uint8(ds: CaptionDataset, size: int) -> np.ndarray:
  """uint8 [N, size, size, 3] RGB of every image of `ds` (4x less device memory than
  normalised float32; `caption.infer.normalize_uint8` normalises on device).

  Images already at `size` are decoded straight into the uint8 array (no float32 copy of
  the whole set: 24,000 views at 128x128 would be 4.7 GB); others are resized as
  `load_images` does, with the same rounding.
  """
  from PIL import Image

  out = np.empty((len(ds), size, size, 3), np.uint8)
  for i, p in enumerate(ds.image_paths):
    im = Image.open(p).convert("RGB")
    if im.size == (size, size):
      out[i] = np.asarray(im, np.uint8)
    else:
      x = np.asarray(im.resize((size, size), Image.BICUBIC), np.float32) / 255.0
      out[i] = np.round(x * 255.0).astype(np.uint8)
  return out
