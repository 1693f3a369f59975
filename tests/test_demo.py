import numpy as np

from datasets.store import Workspace
from labeler.demo import open_demo_workspace
from pipeline.reader import read_skeleton
from pipeline.schema import Skeleton


def test_demo_workspace_builds_and_its_labels_read_true(tmp_path):
    root = open_demo_workspace(tmp_path)
    assert open_demo_workspace(tmp_path) == root  # built once
    with Workspace(root) as ws:
        (spec,) = ws.gauge_types().values()
        images = ws.images()
        labelled = ws.instances()
        assert len(images) == 6 and len(labelled) == 3
        import json

        from labeler.demo import DEMO_DIR

        truth = {
            i["file"]: i["true_value"] for i in json.loads((DEMO_DIR / "demo.json").read_text())["images"]
        }
        for inst in labelled:
            img = ws.image(inst.image_id)
            r = read_skeleton(Skeleton.from_xy(inst.keypoints[:, :2]), spec, image=ws.load(img.id))
            name = next(n for n in truth if n.split(".")[0] in img.original_path)
            assert r.ok and abs(r.value - truth[name]) < 0.005 * 16  # within 0.5 % of full scale
        assert np.all([i.author == "demo" for i in labelled])


def test_the_app_demo_is_read_once_by_the_bundled_model(tmp_path):
    from datasets.review import reading_items
    from pipeline.config import DEFAULT_MODEL

    root = open_demo_workspace(tmp_path, model=DEFAULT_MODEL)
    open_demo_workspace(tmp_path, model=DEFAULT_MODEL)  # opened again: not read twice
    with Workspace(root) as ws:
        items = reading_items(ws)
        assert {it.image_id for it in items} == {im.id for im in ws.images()}
        assert len({(it.image_id, it.reading.get("gauge_index")) for it in items}) == len(items)
        assert all(
            it.gauge_type == "Boiler pressure" for it in items if it.reason not in ("no_gauge", "bad_image")
        )
