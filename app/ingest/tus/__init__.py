"""Resumable upload: a tus 1.0.0 server under ``/api/v1/uploads/``.

Protocol (https://tus.io/protocols/resumable-upload): core (``HEAD``, ``PATCH`` with
``Upload-Offset``), and the extensions ``creation`` (``POST`` with ``Upload-Length`` and
``Upload-Metadata``, answered with ``Location``), ``termination`` (``DELETE``),
``checksum`` (``Upload-Checksum: <algorithm> <base64 digest>`` per PATCH; sha256,
sha1 and md5; a mismatch answers 460 and the chunk is discarded) and ``expiration``
(``Upload-Expires``: an upload is forgotten ``UPLOAD_EXPIRY`` after its creation,
then answers 410; expired uploads are purged when a new one is created). ``OPTIONS``
advertises ``Tus-Version``, ``Tus-Extension``, ``Tus-Max-Size`` and
``Tus-Checksum-Algorithm``. Not implemented: ``concatenation`` and
``creation-defer-length``.

An upload's state lives in the database and its bytes in the object store, so any API
replica serves any request of it (:mod:`app.ingest.tus.state`).

Modules
-------
protocol   the tus headers: parsing, answering, errors (:class:`TusError`)
state      the one owner of an upload's state: its rows, parts, offset, outcome, expiry
upload     a PATCH body into parts (:class:`PartWriter`), the parts read back as one
           archive (:class:`PartsReader`, :class:`UploadedParts`)
endpoints  the routes; the last PATCH reads the parts back and ingests
"""
from app.ingest.tus.endpoints import router

__all__ = ["router"]
