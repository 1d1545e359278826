#include "tls_context.h"

#include <openssl/err.h>
#include <openssl/pem.h>

#include <fstream>
#include <memory>
#include <stdexcept>
#include <string>

namespace shearcell::server {
namespace {

/// OpenSSL's queued errors as text (and the queue emptied), "" when none.
std::string openssl_errors() {
  std::string out;
  while (const unsigned long e = ERR_get_error()) {
    char buf[256];
    ERR_error_string_n(e, buf, sizeof buf);
    out += (out.empty() ? "" : "; ") + std::string(buf);
  }
  return out;
}

void require_readable(const std::filesystem::path& path, const std::string& flag) {
  std::ifstream in(path);
  if (!in) throw std::runtime_error(flag + " " + path.string() + ": cannot read the file");
}

}  // namespace

void load_tls_credentials(SSL_CTX& ctx, const std::filesystem::path& cert,
                          const std::filesystem::path& key) {
  require_readable(cert, "--tls-cert");
  require_readable(key, "--tls-key");
  ERR_clear_error();
  // An encrypted key would make OpenSSL ask for a passphrase on the terminal: a daemon must
  // fail instead.
  SSL_CTX_set_default_passwd_cb(&ctx, [](char*, int, int, void*) { return 0; });
  if (SSL_CTX_use_certificate_chain_file(&ctx, cert.c_str()) != 1) {
    throw std::runtime_error("--tls-cert " + cert.string() +
                             ": not a PEM certificate (chain): " + openssl_errors());
  }
  // Read apart from the context, so that "not a key" and "not this certificate's key" are
  // told apart.
  const std::unique_ptr<BIO, decltype(&BIO_free)> bio(BIO_new_file(key.c_str(), "r"), &BIO_free);
  const std::unique_ptr<EVP_PKEY, decltype(&EVP_PKEY_free)> pkey(
      bio ? PEM_read_bio_PrivateKey(
                bio.get(), nullptr, [](char*, int, int, void*) { return 0; }, nullptr)
          : nullptr,
      &EVP_PKEY_free);
  if (!pkey) {
    throw std::runtime_error("--tls-key " + key.string() +
                             ": not an unencrypted PEM private key: " + openssl_errors());
  }
  if (SSL_CTX_use_PrivateKey(&ctx, pkey.get()) != 1 || SSL_CTX_check_private_key(&ctx) != 1) {
    throw std::runtime_error("--tls-key " + key.string() + ": not the key of the certificate " +
                             cert.string() + ": " + openssl_errors());
  }
  SSL_CTX_set_min_proto_version(&ctx, TLS1_2_VERSION);
  SSL_CTX_set_options(&ctx, SSL_OP_NO_COMPRESSION | SSL_OP_NO_RENEGOTIATION);
}

void check_tls_credentials(const std::filesystem::path& cert, const std::filesystem::path& key) {
  const std::unique_ptr<SSL_CTX, decltype(&SSL_CTX_free)> ctx(SSL_CTX_new(TLS_server_method()),
                                                              &SSL_CTX_free);
  if (!ctx) throw std::runtime_error("OpenSSL: cannot make a TLS context: " + openssl_errors());
  load_tls_credentials(*ctx, cert, key);
}

}  // namespace shearcell::server
