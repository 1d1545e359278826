// The CURVE key files shared by shearcelld and the CLI (proto/curve_keys.h): what is a key,
// what a keypair file and an authorised-keys file may hold, and the errors that name the
// file and line.
#include <gtest/gtest.h>
#include <unistd.h>

#include <filesystem>
#include <fstream>
#include <string>

#include "shearcell/proto/curve_keys.h"

namespace {

namespace fs = std::filesystem;
using namespace shearcell::proto;

class CurveKeys : public ::testing::Test {
 protected:
  void SetUp() override {
    if (!curve_available()) GTEST_SKIP() << "libzmq without CURVE";
    dir_ = fs::temp_directory_path() / ("shearcell_curve_keys_" + std::to_string(::getpid()));
    fs::remove_all(dir_);
    fs::create_directories(dir_);
  }
  void TearDown() override {
    std::error_code ec;
    fs::remove_all(dir_, ec);
  }
  fs::path file(const std::string& name, const std::string& text) const {
    std::ofstream(dir_ / name) << text;
    return dir_ / name;
  }
  /// The message of the KeyError `f` throws ("" when it does not throw).
  template <class F>
  static std::string error_of(F f) {
    try {
      f();
    } catch (const KeyError& e) {
      return e.what();
    }
    return "";
  }
  fs::path dir_;
};

TEST_F(CurveKeys, Z85KeysAreFortyCharactersThatDecode) {
  const CurveKeypair k = generate_curve_keypair();
  EXPECT_TRUE(is_z85_key(k.public_key));
  EXPECT_TRUE(is_z85_key(k.secret_key));
  EXPECT_NE(k.public_key, k.secret_key);
  EXPECT_FALSE(is_z85_key(k.public_key.substr(1)));
  EXPECT_FALSE(is_z85_key(k.public_key + "0"));
  EXPECT_FALSE(is_z85_key(std::string(40, ' ')));  // not the Z85 alphabet
  EXPECT_FALSE(is_z85_key(""));
}

TEST_F(CurveKeys, KeypairFilesRoundTripAndRefuseAMismatchedPair) {
  const CurveKeypair a = generate_curve_keypair(), b = generate_curve_keypair();
  const fs::path path = dir_ / "a.key";
  write_keypair_files(path, a, false);
  const CurveKeypair read = read_keypair_file(path);
  EXPECT_EQ(read.public_key, a.public_key);
  EXPECT_EQ(read.secret_key, a.secret_key);
  EXPECT_EQ(read_public_key(path.string() + ".pub", "--server-key"), a.public_key);
  EXPECT_EQ(read_public_key(path.string(), "--server-key"), a.public_key);  // public= line
  EXPECT_EQ(read_public_key(a.public_key, "--server-key"), a.public_key);   // the key itself
  EXPECT_NE(error_of([&] { write_keypair_files(path, b, false); }).find("exists already"),
            std::string::npos);

  // A hand-edited file pairing a's public key with b's secret.
  const fs::path mixed = file("mixed.key", "public=" + a.public_key + "\nsecret=" + b.secret_key);
  EXPECT_NE(error_of([&] { read_keypair_file(mixed); }).find("not the secret key's"),
            std::string::npos);
  // The secret alone is enough: the public key is derived.
  EXPECT_EQ(read_keypair_file(file("secret.key", "# c\nsecret=" + b.secret_key + "\n")).public_key,
            b.public_key);
  const std::string short_key =
      error_of([&] { read_keypair_file(file("short.key", "secret=abc\n")); });
  EXPECT_NE(short_key.find("short.key:1: secret: not a CURVE key"), std::string::npos) << short_key;
  EXPECT_NE(error_of([&] {
              read_keypair_file(file("other.key", "private=x\n"));
            }).find("other.key:1: expected public=KEY or secret=KEY"),
            std::string::npos);
  EXPECT_NE(error_of([&] { read_keypair_file(dir_ / "absent.key"); }).find("cannot read"),
            std::string::npos);
  EXPECT_NE(error_of([&] {
              read_public_key("nonsense", "--server-key");
            }).find("--server-key: \"nonsense\" is neither a CURVE public key"),
            std::string::npos);
}

TEST_F(CurveKeys, AuthorizedKeysSkipCommentsAndNameBadLines) {
  const CurveKeypair a = generate_curve_keypair(), b = generate_curve_keypair();
  const AuthorizedKeys keys = parse_authorized_keys(
      "# lab clients\n\n" + a.public_key + " alice laptop\n  \t" + b.public_key + "\nnot-a-key\n",
      "authorized");
  EXPECT_EQ(keys.keys.size(), 2u);
  EXPECT_TRUE(keys.keys.count(a.public_key));
  EXPECT_TRUE(keys.keys.count(b.public_key));
  ASSERT_EQ(keys.problems.size(), 1u);
  EXPECT_EQ(keys.problems[0].rfind("authorized:5: not a CURVE public key", 0), 0u)
      << keys.problems[0];
  EXPECT_TRUE(parse_authorized_keys("", "empty").keys.empty());
}

}  // namespace
