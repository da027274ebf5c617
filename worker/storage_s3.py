"""Job files in an S3-compatible bucket, so workers on other machines share them.

The local-filesystem storage only works while the API and every worker see
the same disk.  When workers run on other hosts, the uploads, checkpoints and
results live in a bucket instead: MinIO in the compose stack, AWS S3 (or any
S3-compatible store) in production.  ``open_storage("s3://bucket/prefix")``
builds this class; nothing else in the project knows it is not a disk.

Credentials and the endpoint come from boto3's standard sources (the
``AWS_ACCESS_KEY_ID`` / ``AWS_SECRET_ACCESS_KEY`` / ``AWS_DEFAULT_REGION`` /
``AWS_ENDPOINT_URL_S3`` variables, ``~/.aws``, an instance role), so a worker
on another machine is configured exactly like any other S3 client.  An explicit
``endpoint_url`` wins over those.

Atomicity: an S3 object becomes visible only once its PUT (or the last part
of a multipart upload) has completed, so a reader never sees half a file, the
same promise the local storage keeps with a temporary file and a rename.
Downloads to a local path go through a temporary file in the destination's
directory for the same reason.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import AbstractContextManager, contextmanager
from pathlib import Path
from typing import Any, BinaryIO
from urllib.parse import urlparse

from worker.storage import StorageError, clean_key

# S3 caps DeleteObjects at 1000 keys a request.
_DELETE_BATCH = 1000


class S3StorageError(StorageError):
    """The store refused or could not be reached; the message says which and why."""


class S3Storage:
    """Storage keys as objects ``<prefix>/<key>`` in one bucket."""

    def __init__(
        self,
        url: str,
        *,
        endpoint_url: str | None = None,
        client: Any | None = None,
    ) -> None:
        self.url = url
        self.bucket, self.prefix = parse_s3_url(url)
        self._client = client if client is not None else _make_client(endpoint_url)

    def __repr__(self) -> str:
        return f"S3Storage({self.url!r})"

    # -- writing -----------------------------------------------------------

    def put_file(self, key: str, src_path: str | Path) -> None:
        """Upload a local file; large files go up in parts, still atomically."""
        with self._guard(key):
            self._client.upload_file(os.fspath(src_path), self.bucket, self._name(key))

    def put_bytes(self, key: str, data: bytes) -> None:
        """Store a small blob (a record, a JSON artefact) in one PUT."""
        with self._guard(key):
            self._client.put_object(Bucket=self.bucket, Key=self._name(key), Body=data)

    # -- reading -----------------------------------------------------------

    def get_file(self, key: str, dst_path: str | Path) -> None:
        """Download to ``dst_path``; the file appears whole or not at all."""
        dst = Path(dst_path)
        dst.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=dst.parent, prefix=f".{dst.name}.", suffix=".part")
        os.close(fd)
        try:
            with self._guard(key):
                self._client.download_file(self.bucket, self._name(key), tmp)
            os.replace(tmp, dst)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise

    def open_read(self, key: str) -> BinaryIO:
        """A streaming binary reader: the download is never held in memory whole."""
        with self._guard(key):
            response = self._client.get_object(Bucket=self.bucket, Key=self._name(key))
        return response["Body"]

    def exists(self, key: str) -> bool:
        """Whether the object is there (a HEAD request, no download)."""
        try:
            self.size(key)
        except FileNotFoundError:
            return False
        return True

    def size(self, key: str) -> int:
        """Object size in bytes; FileNotFoundError when there is none."""
        with self._guard(key):
            head = self._client.head_object(Bucket=self.bucket, Key=self._name(key))
        return int(head["ContentLength"])

    # -- removing ----------------------------------------------------------

    def delete_prefix(self, prefix: str) -> None:
        """Remove ``prefix`` and every object under it as a directory (``job1`` spares ``job10``).

        The exact key is deleted too, as the local storage unlinks a file;
        deleting an absent object is not an error in S3, so no HEAD is needed.
        """
        base = self._name(prefix.rstrip("/"))
        names = [*self._list(base + "/"), base]
        for start in range(0, len(names), _DELETE_BATCH):
            batch = names[start : start + _DELETE_BATCH]
            with self._guard(prefix):
                answer = self._client.delete_objects(
                    Bucket=self.bucket,
                    Delete={"Objects": [{"Key": n} for n in batch], "Quiet": True},
                )
            if answer.get("Errors"):
                first = answer["Errors"][0]
                raise S3StorageError(
                    f"could not delete s3://{self.bucket}/{first.get('Key')}: "
                    f"{first.get('Code')} {first.get('Message')}"
                )

    # -- internals ---------------------------------------------------------

    def _name(self, key: str) -> str:
        """The object name of a storage key; ValueError for keys that escape the prefix."""
        return "/".join(p for p in (self.prefix, clean_key(key)) if p)

    def _guard(self, key: str) -> AbstractContextManager[None]:
        return _translated(f"s3://{self.bucket}/{self._name(key)}")

    def _list(self, prefix: str) -> list[str]:
        names: list[str] = []
        paginator = self._client.get_paginator("list_objects_v2")
        with _translated(f"s3://{self.bucket}/{prefix}"):
            for page in paginator.paginate(Bucket=self.bucket, Prefix=prefix):
                names.extend(obj["Key"] for obj in page.get("Contents", []))
        return names


def parse_s3_url(url: str) -> tuple[str, str]:
    """``s3://bucket/some/prefix`` -> ``("bucket", "some/prefix")``.

    A malformed URL is a deployment mistake, so it is a StorageError (what
    open_storage raises for any unusable URL), not a ValueError about a key.
    """
    parsed = urlparse(url)
    if parsed.scheme.lower() != "s3" or not parsed.netloc:
        raise S3StorageError(f"not an S3 storage URL (want s3://bucket[/prefix]): {url!r}")
    if parsed.query or parsed.fragment or parsed.params:
        raise S3StorageError(f"an S3 storage URL takes no query or fragment: {url!r}")
    prefix = parsed.path.strip("/")
    try:
        return parsed.netloc, clean_key(prefix) if prefix else ""
    except ValueError:
        raise S3StorageError(f"invalid prefix in S3 storage URL {url!r}") from None


def _make_client(endpoint_url: str | None) -> Any:
    """A boto3 S3 client from the standard AWS configuration.

    With a custom endpoint (MinIO, SeaweedFS, Ceph) path-style addressing is
    used, because ``bucket.minio:9000`` does not resolve inside a compose
    network; against AWS itself boto3's default (virtual-hosted) applies.
    """
    try:
        import boto3
        from botocore.config import Config
    except ImportError as exc:  # the extra is optional: say how to get it
        raise S3StorageError("s3:// storage needs boto3: pip install 'selfsample[s3]'") from exc
    custom_endpoint = endpoint_url or os.environ.get("AWS_ENDPOINT_URL_S3") or os.environ.get("AWS_ENDPOINT_URL")
    # Retries are left to boto3's own AWS_RETRY_MODE / AWS_MAX_ATTEMPTS.
    config = Config(s3={"addressing_style": "path"}) if custom_endpoint else None
    return boto3.client("s3", endpoint_url=endpoint_url, config=config)


@contextmanager
def _translated(name: str) -> Iterator[None]:
    """Turn botocore errors into the exceptions the local storage raises.

    A missing object is FileNotFoundError whatever the backend, so callers
    handle one exception; anything else becomes S3StorageError naming the
    object and the server's reason instead of a botocore traceback.
    """
    from boto3.exceptions import S3UploadFailedError
    from botocore.exceptions import BotoCoreError, ClientError

    try:
        yield
    except S3UploadFailedError as exc:
        raise S3StorageError(f"upload to {name} failed: {exc}") from exc
    except ClientError as exc:
        error = exc.response.get("Error", {})
        code = str(error.get("Code", ""))
        status = exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode")
        if code in {"404", "NoSuchKey", "NotFound"} or (status == 404 and code != "NoSuchBucket"):
            raise FileNotFoundError(f"no such object: {name}") from exc
        reason = error.get("Message") or code
        raise S3StorageError(f"S3 refused {name} ({code or status}): {reason}") from exc
    except BotoCoreError as exc:
        raise S3StorageError(f"S3 request for {name} failed: {exc}") from exc
