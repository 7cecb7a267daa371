"""Open a HUGS run directory: validated grasps per contact mode and object size (DuckDB), one
validated grasp's row (pyarrow), and that grasp's scene rebuilt in MuJoCo's Python bindings at its
grasp and squeeze keyframes, with the contacts MuJoCo finds between the hand and the object.

    python examples/python/explore_run.py out/run [--hugs target/release/hugs]

Needs pyarrow, duckdb, numpy and mujoco (scripts/setup.sh puts them in .deps/venv).
"""

import argparse
import glob
import json
import os
import subprocess
import sys
import tempfile

import duckdb
import mujoco
import pyarrow.parquet as pq


def validated_per_mode_and_size(run):
    """Attempts and validated grasps per contact mode and half-diagonal, from the grasp shards
    joined with the run's scene catalog."""
    return duckdb.sql(
        f"""
        select g.mode, round(s.half_diagonal_m * 100, 1) as half_diagonal_cm,
               count(*) as attempts, count(*) filter (where g.success) as validated
        from read_parquet('{run}/grasps/*.parquet') g
        join read_parquet('{run}/scenes.parquet') s using (scene_id)
        group by all order by g.mode, half_diagonal_cm"""
    )


def first_validated(run):
    """(shard, row index in it, row) of the first validated single-hand grasp of the run."""
    for shard in sorted(glob.glob(f"{run}/grasps/*.parquet")):
        table = pq.read_table(shard)
        for i, row in enumerate(table.select(["success", "right_grasp_qpos", "left_grasp_qpos"]).to_pylist()):
            if row["success"] and bool(row["right_grasp_qpos"]) != bool(row["left_grasp_qpos"]):
                return shard, i, table.slice(i, 1).to_pylist()[0]
    return None


def hand_object_contacts(model, data):
    """(contacts, deepest penetration in mm) between the object's geoms and every other geom."""
    obj = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
    n, deepest = 0, 0.0
    for c in data.contact[: data.ncon]:
        bodies = {model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]}
        if obj in bodies and 0 not in bodies:  # body 0 is the world: the table
            n += 1
            deepest = max(deepest, -c.dist * 1000.0)
    return n, deepest


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("run", help="a run directory written by `hugs run` or `hugs coordinator`")
    parser.add_argument("--hugs", default="target/release/hugs", help="the hugs binary (for `hugs sim export`)")
    args = parser.parse_args()

    print(validated_per_mode_and_size(args.run))

    found = first_validated(args.run)
    if found is None:
        sys.exit(f"{args.run}: no validated single-hand grasp to rebuild")
    shard, index, row = found
    side = "right" if row["right_grasp_qpos"] else "left"
    names = json.loads(pq.read_schema(shard).metadata[f"joint_names_{side}".encode()])
    locked = json.loads(pq.read_schema(shard).metadata[b"hugs.locked_joints"]).get(side, [])
    print(f"rebuilding: {row['scene_id']} attempt {row['attempt_index']}, {row['mode']}, {side} hand, "
          f"wrist {[round(v, 4) for v in row[f'{side}_grasp_wrist']]} (x, y, z, qw, qx, qy, qz)")

    with tempfile.TemporaryDirectory() as out:
        export = subprocess.run([args.hugs, "sim", "export", "--in", shard, "--row", str(index), "--out", out],
                                capture_output=True, text=True)
        if export.returncode != 0:
            sys.exit(f"hugs sim export failed:\n{export.stderr}")
        model = mujoco.MjModel.from_xml_path(os.path.join(out, "scene.xml"))
        data = mujoco.MjData(model)
        for key in ["grasp", "squeeze"]:
            mujoco.mj_resetDataKeyframe(model, data, mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, key))
            mujoco.mj_forward(model, data)
            # The scene's joints hold the row's values (the locked joints are not in the scene).
            worst = 0.0
            for name, value in zip(names, row[f"{side}_{key}_qpos"]):
                if name in locked:
                    continue
                j = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)
                worst = max(worst, abs(data.qpos[model.jnt_qposadr[j]] - value))
            n, deepest = hand_object_contacts(model, data)
            print(f"{key}: {n} hand-object contacts, deepest {deepest:.2f} mm, "
                  f"joints within {worst:.1e} of the row")


if __name__ == "__main__":
    main()
