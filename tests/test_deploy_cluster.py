"""The Kubernetes manifests and the compose cluster profile, checked without a cluster (no
kubectl/helm/kubeconform installs here): parsed YAML, the fields the API server requires, and
the settings each replica would run with, through roompose's own loader."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import pytest
import yaml

from roompose.settings import load_settings

ROOT = Path(__file__).resolve().parents[1]
K8S = ROOT / "deploy" / "k8s"


def _docs(name: str) -> list[dict[str, Any]]:
    return [d for d in yaml.safe_load_all((K8S / name).read_text()) if d]


def _by_kind() -> dict[str, dict[str, Any]]:
    kust = yaml.safe_load((K8S / "kustomization.yaml").read_text())
    out: dict[str, dict[str, Any]] = {}
    for res in kust["resources"]:
        for d in _docs(res):
            assert {"apiVersion", "kind", "metadata"} <= d.keys(), res
            assert d["metadata"]["name"], res
            out[d["kind"]] = d
    return out


def test_manifests_have_a_replicated_deployment_with_probes_pdb_and_config() -> None:
    k = _by_kind()
    assert {"Deployment", "Service", "PodDisruptionBudget", "ConfigMap"} <= k.keys()
    dep = k["Deployment"]
    assert dep["apiVersion"] == "apps/v1"
    spec = dep["spec"]
    assert spec["replicas"] >= 2
    labels = spec["template"]["metadata"]["labels"]
    assert spec["selector"]["matchLabels"].items() <= labels.items()
    (c,) = spec["template"]["spec"]["containers"]
    assert c["readinessProbe"]["httpGet"]["path"] == "/readyz"
    assert c["livenessProbe"]["httpGet"]["path"] == "/livez"
    port_names = {p["name"] for p in c["ports"]}
    assert c["readinessProbe"]["httpGet"]["port"] in port_names
    env = {e["name"]: e for e in c["env"]}
    assert "ROOMPOSE_CLUSTER__INSTANCE_ID" in env and "ROOMPOSE_CLUSTER__ADVERTISE_URL" in env
    assert {"secretRef": {"name": "roompose-secrets"}} in c["envFrom"]
    mounts = {m["name"] for m in c["volumeMounts"]}
    vols = {v["name"]: v for v in spec["template"]["spec"]["volumes"]}
    assert mounts <= vols.keys()
    assert vols["config"]["configMap"]["name"] == k["ConfigMap"]["metadata"]["name"]
    pdb = k["PodDisruptionBudget"]
    assert pdb["apiVersion"] == "policy/v1"
    assert pdb["spec"]["selector"]["matchLabels"].items() <= labels.items()
    assert "maxUnavailable" in pdb["spec"] or "minAvailable" in pdb["spec"]
    svc = k["Service"]
    assert svc["spec"]["selector"].items() <= labels.items()
    # The secret is created by the operator, never shipped with real values.
    assert "secret.example.yaml" not in yaml.safe_load((K8S / "kustomization.yaml").read_text())[
        "resources"
    ]


def test_the_configmap_and_the_example_secret_load_as_a_cluster(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    k = _by_kind()
    cfg = tmp_path / "config.yaml"
    cfg.write_text(k["ConfigMap"]["data"]["config.yaml"])
    (secret,) = _docs("secret.example.yaml")
    for key in [k2 for k2 in os.environ if k2.upper().startswith("ROOMPOSE_")]:
        monkeypatch.delenv(key)
    for key, value in secret["stringData"].items():
        monkeypatch.setenv(key, str(value))
    monkeypatch.setenv("ROOMPOSE_CLUSTER__INSTANCE_ID", "roompose-0")
    s = load_settings(str(cfg))
    assert s.cluster is not None and s.cluster.instance_id == "roompose-0"
    assert s.database.url.startswith("postgresql+asyncpg://")
    assert s.sensors and s.auth.tokens


def test_compose_cluster_profile_runs_three_replicas_on_postgresql() -> None:
    doc = yaml.safe_load((ROOT / "deploy" / "docker-compose.yml").read_text())
    svc = doc["services"]["roompose-cluster"]
    assert svc["profiles"] == ["cluster"]
    assert svc["deploy"]["replicas"] == 3
    assert svc["environment"]["ROOMPOSE_DATABASE__URL"].startswith("postgresql+asyncpg://")
    assert "ROOMPOSE_CLUSTER__LEASE_S" in svc["environment"]
    assert svc["depends_on"]["postgres"]["condition"] == "service_healthy"
