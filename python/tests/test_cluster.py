"""The cluster recipes of python/cluster/, run as their schedulers would run them (one
process per array task / completion index, with the scheduler's variables set, then the
merge), against the local campaign."""

import os
import pathlib
import re
import subprocess

import yaml

from conftest import ROOT, assert_same_campaign

CLUSTER = ROOT / "python" / "cluster"
FLAGS = "--model cart_pole --task upright --controllers smooth --runs 9 --duration 1.5 --disturbance uniform"


def test_the_slurm_job_array_gives_the_local_campaign(smpc, smpc_bin, tmp_path):
    smpc("campaign", *FLAGS.split(), "--jobs", "2", "--out", tmp_path / "local")
    env = dict(os.environ, SMPC=str(smpc_bin), SMPC_DIR=str(tmp_path / "slurm"), SMPC_CAMPAIGN=FLAGS,
               SLURM_ARRAY_TASK_COUNT="3", SLURM_CPUS_PER_TASK="1")
    script = str(CLUSTER / "slurm-campaign.sh")
    for i in (1, 2, 3):
        subprocess.run(["bash", script], env=dict(env, SLURM_ARRAY_TASK_ID=str(i)), check=True, capture_output=True)
    subprocess.run(["bash", script], env=dict(env, SMPC_MERGE="1"), check=True, capture_output=True)
    assert_same_campaign(tmp_path / "local", tmp_path / "slurm" / "campaign")
    # Outside a job array it says so.
    p = subprocess.run(["bash", script], env=dict(os.environ, SMPC=str(smpc_bin)), capture_output=True, text=True)
    assert p.returncode != 0 and "run as a job array" in p.stderr


def test_the_kubernetes_indexed_job_gives_the_local_campaign(smpc, smpc_bin, tmp_path):
    shard_job, merge_job = list(yaml.safe_load_all((CLUSTER / "k8s-campaign.yaml").read_text()))
    spec = shard_job["spec"]
    assert spec["completionMode"] == "Indexed"
    n = spec["completions"]
    shard_cmd = spec["template"]["spec"]["containers"][0]["args"][0]
    merge_cmd = merge_job["spec"]["template"]["spec"]["containers"][0]["args"][0]
    # The shard count in the commands is the Job's.
    assert f"/{n} " in shard_cmd and f"-eq {n} ]" in merge_cmd
    # Fewer runs, so that the test is quick; the rest of the command as written.
    flags = re.search(r"smpc campaign (.*?) --shard", shard_cmd, re.S).group(1)
    assert "--runs 10000" in flags
    small = lambda c: c.replace("--runs 10000", "--runs 16 --duration 1.5").replace("/results", str(tmp_path / "results"))
    env = dict(os.environ, PATH=f"{smpc_bin.parent}:{os.environ['PATH']}")
    for index in range(n):
        subprocess.run(["sh", "-c", small(shard_cmd)], env=dict(env, JOB_COMPLETION_INDEX=str(index)),
                       check=True, capture_output=True)
    subprocess.run(["sh", "-c", small(merge_cmd)], env=env, check=True, capture_output=True, timeout=120)
    smpc("campaign", *small(flags).split(), "--jobs", "2", "--out", tmp_path / "local")
    assert_same_campaign(tmp_path / "local", tmp_path / "results" / "campaign")
