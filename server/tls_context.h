// The daemon's TLS credentials for REST (--tls-cert, --tls-key): a PEM certificate chain and
// its private key, loaded by OpenSSL into the server's SSL_CTX. Checked once at start (so a
// bad file is a configuration error naming it), then loaded again by the HTTPS server itself.
#pragma once

#include <openssl/ssl.h>

#include <filesystem>

namespace shearcell::server {

/// Loads the chain and key into `ctx`, checks that they match, and sets TLS 1.2 as the oldest
/// version. Throws std::runtime_error naming the file and OpenSSL's reason.
void load_tls_credentials(SSL_CTX& ctx, const std::filesystem::path& cert,
                          const std::filesystem::path& key);

/// load_tls_credentials into a scratch context: whether the files would do.
void check_tls_credentials(const std::filesystem::path& cert, const std::filesystem::path& key);

}  // namespace shearcell::server
