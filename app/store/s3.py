"""Objects and upload parts in an S3 bucket (AWS S3, Ceph RGW, SeaweedFS, MinIO, …).

Keys under the configured prefix::

    <prefix>objects/ab/cdef...        one object per distinct SHA-256
    <prefix>uploads/<id>/<offset>-…   the parts of a resumable upload in progress
    <prefix>probes/<uuid>             the start-up check's probe (deleted at once)

**Verified on write.** Every PUT carries ``x-amz-checksum-sha256``: the object's name
(or the part's digest, computed as it arrived). The store computes the SHA-256 of the
bytes it receives and refuses them (``BadDigest``) when they differ, and nothing
appears: a PUT is atomic. An object above :data:`SINGLE_PUT_MAX_BYTES` goes up as a
multipart upload whose parts carry their own checksums and which is completed only
once the whole file hashed to its name. New objects are written with ``If-None-Match:
*``, so of two requests storing the same content only one is told it created it.
**Verified on read** by :func:`~app.store.base.verified_chunks`.

The payload is not signed again (``payload_signing_enabled`` off, ``when_required``
checksums): the signed checksum header already binds the bytes, and the SHA-256 is
computed once, by whoever has the bytes first.
"""
from __future__ import annotations

import base64
import contextlib
import hashlib
import io
import os
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from app.store.base import (
    CHUNK_BYTES,
    CreatedObjects,
    DamagedObject,
    MissingObject,
    ObjectStore,
    PartStream,
    StoreError,
    StoreMisconfigured,
    StoreUnavailable,
    check_name,
    object_key,
    part_prefix,
)
from app.store.streamed import StreamedPut

#: Larger objects go up in parts (S3 allows 5 GiB in one PUT).
SINGLE_PUT_MAX_BYTES = 4 << 30
MULTIPART_PART_BYTES = 256 << 20
_T = TypeVar("_T")
_UNAVAILABLE_CODES = {"SlowDown", "ServiceUnavailable", "InternalError", "RequestTimeout",
                      "503", "500", "502", "504"}


def _b64(hex_digest: str) -> str:
    return base64.b64encode(bytes.fromhex(hex_digest)).decode("ascii")


def _code(exc: Any) -> str:
    return str(exc.response.get("Error", {}).get("Code", ""))


def _status(exc: Any) -> int:
    return int(exc.response.get("ResponseMetadata", {}).get("HTTPStatusCode", 0) or 0)


class _FileSlice(io.RawIOBase):
    """``size`` bytes of an open file from ``start``: a seekable body for one part."""

    def __init__(self, f: io.BufferedReader, start: int, size: int):
        self._f, self._start, self._size, self._pos = f, start, size, 0

    def readable(self) -> bool:
        return True

    def seekable(self) -> bool:
        return True

    def tell(self) -> int:
        return self._pos

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        base = {os.SEEK_SET: 0, os.SEEK_CUR: self._pos, os.SEEK_END: self._size}[whence]
        self._pos = max(0, min(self._size, base + offset))
        return self._pos

    def read(self, n: int = -1) -> bytes:
        n = self._size - self._pos if n is None or n < 0 else min(n, self._size - self._pos)
        if n <= 0:
            return b""
        self._f.seek(self._start + self._pos)
        data = self._f.read(n)
        self._pos += len(data)
        return data

    def __len__(self) -> int:
        return self._size


class S3Store(ObjectStore):
    """A bucket (and key prefix) on an S3 endpoint."""

    def __init__(self, bucket: str, prefix: str = "", *, endpoint_url: str | None = None,
                 region: str | None = None, access_key_id: str | None = None,
                 secret_access_key: str | None = None, timeout_s: float = 30.0):
        import boto3
        from botocore.config import Config

        self.bucket = bucket
        self.prefix = prefix.strip("/") + "/" if prefix.strip("/") else ""
        where = endpoint_url or "AWS"
        self.description = f"s3://{bucket}/{self.prefix} at {where}"
        config = Config(
            request_checksum_calculation="when_required",
            response_checksum_validation="when_required",
            s3={"addressing_style": "path", "payload_signing_enabled": False},
            retries={"max_attempts": 3, "mode": "standard"},
            connect_timeout=min(timeout_s, 5.0), read_timeout=timeout_s,
            max_pool_connections=32,
        )
        session = boto3.session.Session()
        where_and_who = {"endpoint_url": endpoint_url, "region_name": region or "us-east-1",
                         "aws_access_key_id": access_key_id,
                         "aws_secret_access_key": secret_access_key}
        self.client = session.client("s3", config=config, **where_and_who)
        # A streamed part's body cannot be rewound: its PUT is tried once (the tus client
        # resends the chunk after a 503).
        self.stream_client = session.client(
            "s3", config=config.merge(Config(retries={"total_max_attempts": 1})),
            **where_and_who)

    # -- errors --------------------------------------------------------------------------
    def _call(self, what: str, fn: Callable[..., _T], **kwargs: Any) -> _T:
        from botocore.exceptions import (
            ClientError,
            ConnectionError,
            HTTPClientError,
            NoCredentialsError,
        )

        try:
            return fn(Bucket=self.bucket, **kwargs)
        except (HTTPClientError, ConnectionError) as exc:  # refused, reset, timed out
            raise StoreUnavailable(f"{what}: {exc}") from exc
        except NoCredentialsError as exc:
            raise StoreMisconfigured(f"{self.description}: no credentials configured (set "
                                     "TREMOR_S3_ACCESS_KEY_ID and TREMOR_S3_SECRET_ACCESS_KEY)"
                                     ) from exc
        except ClientError as exc:
            if _code(exc) in _UNAVAILABLE_CODES or _status(exc) >= 500:
                raise StoreUnavailable(f"{what}: {_code(exc)}") from exc
            raise

    def _key(self, key: str) -> str:
        return self.prefix + key

    # -- objects -------------------------------------------------------------------------
    def exists(self, sha256: str) -> bool:
        from botocore.exceptions import ClientError

        try:
            self._call("head", self.client.head_object, Key=self._key(object_key(sha256)))
        except ClientError as exc:
            if _status(exc) == 404 or _code(exc) in ("404", "NoSuchKey", "NotFound"):
                return False
            raise StoreError(f"{self.description}: HEAD {sha256}: {exc}") from exc
        return True

    def put_file(self, src: Path, sha256: str, created: CreatedObjects, *,
                 hashed: bool = False) -> bool:
        from botocore.exceptions import ClientError

        key = self._key(object_key(sha256))
        try:
            if self.exists(sha256):
                return False
            size = src.stat().st_size
            try:
                if size <= SINGLE_PUT_MAX_BYTES:
                    with open(src, "rb") as body:
                        self._call("put", self.client.put_object, Key=key, Body=body,
                                   ContentLength=size, ChecksumSHA256=_b64(sha256),
                                   IfNoneMatch="*")
                else:
                    self._put_multipart(src, size, key, sha256)
            except ClientError as exc:
                if _code(exc) in ("PreconditionFailed", "ConditionalRequestConflict"):
                    return False  # another request stored it a moment ago
                if _code(exc) in ("BadDigest", "XAmzContentSHA256Mismatch", "InvalidDigest"):
                    raise DamagedObject(f"{src} does not hash to {sha256}: not stored") from exc
                raise StoreError(f"{self.description}: PUT {sha256}: {exc}") from exc
            created.names.append(sha256)
            return True
        finally:
            src.unlink(missing_ok=True)

    def _put_multipart(self, src: Path, size: int, key: str, sha256: str) -> None:
        upload = self._call("create multipart", self.client.create_multipart_upload, Key=key,
                            ChecksumAlgorithm="SHA256")
        upload_id = upload["UploadId"]
        whole = hashlib.sha256()
        parts = []
        try:
            with open(src, "rb") as f:
                for number, start in enumerate(range(0, size, MULTIPART_PART_BYTES), 1):
                    n = min(MULTIPART_PART_BYTES, size - start)
                    part = hashlib.sha256()
                    f.seek(start)
                    left = n
                    while left:
                        chunk = f.read(min(CHUNK_BYTES * 8, left))
                        part.update(chunk)
                        whole.update(chunk)
                        left -= len(chunk)
                    checksum = base64.b64encode(part.digest()).decode("ascii")
                    r = self._call("upload part", self.client.upload_part, Key=key,
                                   UploadId=upload_id, PartNumber=number,
                                   Body=_FileSlice(f, start, n), ContentLength=n,
                                   ChecksumSHA256=checksum)
                    parts.append({"PartNumber": number, "ETag": r["ETag"],
                                  "ChecksumSHA256": checksum})
            if whole.hexdigest() != sha256:
                raise DamagedObject(f"{src} does not hash to {sha256}: not stored")
            self._call("complete multipart", self.client.complete_multipart_upload, Key=key,
                       UploadId=upload_id, MultipartUpload={"Parts": parts})
        except BaseException:
            # the store may be away: its lifecycle rule for incomplete uploads cleans up
            with contextlib.suppress(Exception):
                self.client.abort_multipart_upload(Bucket=self.bucket, Key=key,
                                                   UploadId=upload_id)
            raise

    def _body_chunks(self, what: str, key: str) -> Iterator[bytes]:
        from botocore.exceptions import ClientError, HTTPClientError, ResponseStreamingError

        try:
            body = self._call(what, self.client.get_object, Key=key)["Body"]
        except ClientError as exc:
            if _code(exc) in ("NoSuchKey", "404") or _status(exc) == 404:
                raise MissingObject(f"{key} is missing from {self.description}") from exc
            raise StoreError(f"{self.description}: GET {key}: {exc}") from exc
        try:
            yield from body.iter_chunks(CHUNK_BYTES)
        except (HTTPClientError, ResponseStreamingError, OSError) as exc:
            raise StoreUnavailable(f"reading {key}: {exc}") from exc
        finally:
            body.close()

    def chunks(self, sha256: str) -> Iterator[bytes]:
        return self._body_chunks("get", self._key(object_key(sha256)))

    def _list(self, prefix: str) -> Iterator[dict]:
        from botocore.exceptions import ClientError

        token: dict[str, str] = {}
        while True:
            try:
                page = self._call("list", self.client.list_objects_v2,
                                  Prefix=self._key(prefix), **token)
            except ClientError as exc:
                raise StoreError(f"{self.description}: LIST {prefix}: {exc}") from exc
            yield from page.get("Contents", [])
            if not page.get("IsTruncated"):
                return
            token = {"ContinuationToken": page["NextContinuationToken"]}

    def objects(self) -> Iterator[tuple[str, int]]:
        start = len(self._key("objects/"))
        for item in self._list("objects/"):
            rel = item["Key"][start:]
            folder, _, rest = rel.partition("/")
            try:
                check_name(folder + rest)
            except ValueError:
                continue
            if len(folder) == 2:
                yield folder + rest, int(item["Size"])

    def stray_files(self) -> list[str]:
        start = len(self.prefix)
        stray = []
        for item in self._list("objects/"):
            rel = item["Key"][start:]
            parts = rel.split("/")
            ok = len(parts) == 3 and len(parts[1]) == 2
            if ok:
                try:
                    check_name(parts[1] + parts[2])
                except ValueError:
                    ok = False
            if not ok:
                stray.append(rel)
        return stray

    def delete(self, sha256: str) -> None:
        self._call("delete", self.client.delete_object, Key=self._key(object_key(sha256)))

    # -- upload parts --------------------------------------------------------------------
    def put_part(self, key: str, data: bytes | bytearray | memoryview, sha256: str) -> None:
        if not key.startswith("uploads/"):
            raise ValueError(f"not an upload part key: {key!r}")
        self._put_part(self.client, key, bytes(data) if isinstance(data, memoryview) else data,
                       len(data), sha256)

    def open_part(self, key: str, size: int, sha256: str) -> PartStream:
        if not key.startswith("uploads/"):
            raise ValueError(f"not an upload part key: {key!r}")
        if size > SINGLE_PUT_MAX_BYTES:
            raise ValueError(f"a streamed part holds at most {SINGLE_PUT_MAX_BYTES} bytes")

        def put(body: Any) -> None:
            self._put_part(self.stream_client, key, body, size, sha256)

        return StreamedPut(put, size, f"upload part {key}")

    def _put_part(self, client: Any, key: str, body: Any, size: int, sha256: str) -> None:
        from botocore.exceptions import ClientError

        try:
            self._call("put part", client.put_object, Key=self._key(key), Body=body,
                       ContentLength=size, ChecksumSHA256=_b64(sha256))
        except ClientError as exc:
            if _code(exc) in ("BadDigest", "XAmzContentSHA256Mismatch", "InvalidDigest"):
                raise DamagedObject(f"upload part {key} arrived damaged: not stored") from exc
            raise StoreError(f"{self.description}: PUT {key}: {exc}") from exc

    def part_chunks(self, key: str) -> Iterator[bytes]:
        return self._body_chunks("get part", self._key(key))

    def delete_parts(self, upload_id: str) -> None:
        keys = [{"Key": item["Key"]} for item in self._list(part_prefix(upload_id))]
        for i in range(0, len(keys), 1000):
            self._call("delete parts", self.client.delete_objects,
                       Delete={"Objects": keys[i:i + 1000], "Quiet": True})

    def upload_ids(self) -> list[str]:
        start = len(self._key("uploads/"))
        return sorted({item["Key"][start:].split("/", 1)[0] for item in self._list("uploads/")})

    # -- health --------------------------------------------------------------------------
    def check(self) -> None:
        """Bucket, credentials and write permission, each with its own line."""
        from botocore.exceptions import ClientError

        try:
            self._call("check", self.client.head_bucket)
        except ClientError as exc:
            status = _status(exc)
            if status == 404 or _code(exc) in ("NoSuchBucket", "404"):
                raise StoreMisconfigured(f"{self.description}: the bucket {self.bucket!r} "
                                         "does not exist") from exc
            if status in (401, 403):
                raise StoreMisconfigured(f"{self.description}: the credentials were refused "
                                         "or may not use this bucket (HTTP "
                                         f"{status})") from exc
            raise StoreMisconfigured(f"{self.description}: {exc}") from exc
        key = self._key(f"probes/{uuid.uuid4().hex}")
        data = b"tremor store probe\n"
        digest = hashlib.sha256(data).hexdigest()
        try:
            self._call("check", self.client.put_object, Key=key, Body=data,
                       ChecksumSHA256=_b64(digest))
            got = self._call("check", self.client.get_object, Key=key)["Body"].read()
            self._call("check", self.client.delete_object, Key=key)
        except ClientError as exc:
            raise StoreMisconfigured(f"{self.description}: may not write, read and delete "
                                     f"objects ({_code(exc) or exc})") from exc
        if got != data:
            raise StoreMisconfigured(f"{self.description}: a probe object read back differs")
