"""`pipeline serve`: a study's recordings as one dataset of a Rerun catalog server
(`rerun.server.Server`, rerun-sdk 0.41) on 127.0.0.1, with the catalog's write calls refused.

The server has no authentication, no Unix socket and no read-only mode: any local user who
can reach the port may call every method of its gRPC service as the serving user.  Left open,
`register("file:///...")` reads any file this user can read (its first bytes come back in the
error) and adds it to the dataset, `create_table(url="file:///...")` creates folders, and
`delete()` removes the dataset.  The server's testing hook `_inject_error(method)` makes a
method fail with NotFound before it runs; every method that writes is set to fail, and the
server is checked to refuse one (a newer rerun-sdk without the hook: `serve` refuses to start).
The read calls stay open to every local user (as the recordings' files are, under the usual
umask)."""

from __future__ import annotations

import uuid

# the methods of rerun.cloud.v1alpha1.RerunCloudService in rerun-sdk 0.41 (pinned <0.42 in
# pyproject.toml; tests/test_serve_verify.py checks that the installed bindings have no other):
# those that read stay open, those that change the catalog or a file, or hand out write access, fail
READ_METHODS = (
    "DoBandwidthTest",
    "FetchChunks",
    "FindChunks",
    "FindEntries",
    "GetAssetsForSegment",
    "GetDatasetManifestSchema",
    "GetDatasetSchema",
    "GetRrdManifest",
    "GetSchemas",
    "GetSegmentProperties",
    "GetSegmentTableSchema",
    "GetTableSchema",
    "QueryDataset",
    "QueryTasks",
    "QueryTasksOnCompletion",
    "ReadDatasetEntry",
    "ReadTableEntry",
    "ScanDatasetManifest",
    "ScanSegmentTable",
    "ScanTable",
    "Version",
    "WatchEvents",
    "WhoAmI",
)
WRITE_METHODS = (
    "CreateDatasetEntry",
    "CreateTableEntry",
    "DeleteEntry",
    "UpdateEntry",
    "UpdateDatasetEntry",
    "UpdateTableEntry",
    "RegisterWithDataset",
    "UnregisterFromDataset",
    "RegisterTable",
    "WriteTable",
    "SetSegmentProperties",
    "DeleteSegmentProperties",
    "DoMaintenance",
    "DoGlobalMaintenance",
    "CancelTasks",
    "GetWriteAccessGrant",
    "GetMultipartUploadPartGrants",
    "CompleteMultipartUpload",
    "AbortMultipartUpload",
)


class WritesNotRefused(Exception):
    pass


def read_only_server(name: str, recordings, port: int | None, allow_writes: bool = False, blueprint=None):
    """A running rerun.server.Server on 127.0.0.1 with the dataset `name` of `recordings` and,
    given a blueprint file (.rbl), that blueprint as the dataset's default (registered before
    the writes are refused), its write methods refused (unless `allow_writes`).  Raises
    WritesNotRefused (the server shut down) when this rerun-sdk cannot be made to refuse them."""
    from pathlib import Path

    import rerun as rr

    srv = rr.server.Server(host="127.0.0.1", port=port, datasets={name: [str(r) for r in recordings]})
    if blueprint is not None:
        try:
            srv.client().get_dataset(name).register_blueprint(Path(blueprint).resolve().as_uri())
        except Exception:
            srv.shutdown()
            raise
    if allow_writes:
        return srv
    try:
        for m in WRITE_METHODS:
            srv._inject_error(m)
        _check_refuses_writes(srv)
    except Exception as e:
        srv.shutdown()
        raise WritesNotRefused(
            f"this rerun-sdk's server cannot be made to refuse writes ({str(e).splitlines()[0][:160]}); "
            "every local user could then read your files through it. "
            "Serve anyway with --allow-local-writes, or use `pipeline view`"
        ) from None
    return srv


def _check_refuses_writes(srv) -> None:
    probe = f"probe-{uuid.uuid4().hex[:8]}"
    try:
        srv.client().create_dataset(probe)
    except Exception as e:
        if "injected error" in str(e):
            return
        raise
    raise RuntimeError("a test dataset was created")
